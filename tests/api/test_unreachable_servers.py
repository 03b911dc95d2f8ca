"""With PostgreSQL and Redis unreachable the API still answers: 200 alive, 503 not ready."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.app import create_app
from services.settings import Settings

PROBLEM = "application/problem+json"


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    # Port 1 on the loopback refuses at once: nothing listens there.
    settings = Settings(
        database_url="postgresql://nobody@127.0.0.1:1/c3dsim",
        redis_url="redis://127.0.0.1:1/0",
        data_dir=tmp_path,
    )
    # A key to look up: without one the answer would be 401 before any database.
    key = {"Authorization": "Bearer c3d_" + "k" * 43}
    with TestClient(create_app(settings), raise_server_exceptions=False, headers=key) as client:
        yield client


@pytest.mark.timeout(60)
def test_healthz_answers_while_readyz_names_what_is_down(client: TestClient) -> None:
    assert client.get("/healthz").status_code == 200
    ready = client.get("/readyz")
    assert ready.status_code == 503
    assert ready.headers["content-type"] == PROBLEM
    body = ready.json()
    assert body["checks"] == {"postgres": "down", "redis": "down"}
    assert "postgres" in body["detail"] and "redis" in body["detail"]


@pytest.mark.timeout(60)
def test_a_request_needing_the_database_answers_503(client: TestClient) -> None:
    response = client.post(
        "/v1/comparisons",
        json={"reference_id": str(uuid.uuid4()), "candidate_id": str(uuid.uuid4())},
    )
    assert response.status_code == 503
    assert response.headers["content-type"] == PROBLEM
    assert response.json()["code"] == "database_unavailable"
    assert client.get(f"/v1/recordings/{uuid.uuid4()}").status_code == 503
