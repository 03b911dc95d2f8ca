"""With Redis down, a comparison is still accepted: the row is the source of truth.

Real PostgreSQL (migrated), the real app in process, and a Redis URL where
nothing listens: publishing fails, is logged, and the client still gets 202.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from devstack.servers import start_postgres
from services.db.migrate import upgrade
from services.settings import Settings
from tests.e2e.client import bearer, make_key

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    base = tmp_path_factory.mktemp("queue-down")
    postgres = start_postgres(base)
    try:
        upgrade(postgres.url)
        settings = Settings(
            database_url=postgres.url, redis_url="redis://127.0.0.1:1/0", data_dir=base / "data"
        )
        key = make_key(postgres.url)
        with TestClient(
            create_app(settings), raise_server_exceptions=False, headers=bearer(key)
        ) as client:
            yield client
    finally:
        postgres.stop()


def test_a_comparison_is_accepted_and_stays_queued_when_publishing_fails(
    client: TestClient, corpus: Path, caplog: pytest.LogCaptureFixture
) -> None:
    sample = corpus / "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d"
    with open(sample, "rb") as file:
        uploaded = client.post("/v1/recordings", files={"file": (sample.name, file)})
    assert uploaded.status_code == 201, uploaded.text
    recording = uploaded.json()["id"]

    with caplog.at_level(logging.ERROR, logger="c3dsim.api.comparisons"):
        response = client.post(
            "/v1/comparisons", json={"reference_id": recording, "candidate_id": recording}
        )
    assert response.status_code == 202, response.text
    assert any(r.message == "could not queue a comparison" for r in caplog.records)
    polled = client.get(response.headers["location"])
    assert polled.status_code == 200 and polled.json()["status"] == "queued"

    ready = client.get("/readyz")
    assert ready.status_code == 503
    assert ready.json()["checks"] == {"postgres": "ok", "redis": "down"}
