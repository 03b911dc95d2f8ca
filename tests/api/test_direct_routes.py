"""The comparisons' direct routes answer exactly as FastAPI's dependency solving did.

``POST /v1/comparisons`` and ``GET /v1/comparisons/{id}`` read their
parameters by hand in the common case (``api.direct_routes``) and leave
everything else to FastAPI. Here each request that takes the direct path is
set against one that FastAPI handles (the same comparison under a spelling of
its id only FastAPI takes, the app with a dependency override), and the
refusals FastAPI made (an id that is no UUID, a bad ``Idempotency-Key``) are
checked to be the same problems. Real PostgreSQL and Redis, the app in process.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from api import comparisons
from api.app import create_app
from api.auth import require_tenant
from api.direct_routes import DirectRoute
from devstack.servers import start_postgres, start_redis
from services.db.migrate import upgrade
from services.settings import Settings
from tests.e2e.client import bearer, make_key

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory, corpus: Path) -> Iterator[TestClient]:
    base = tmp_path_factory.mktemp("direct-routes")
    postgres = start_postgres(base)
    redis_server = start_redis(base)
    try:
        upgrade(postgres.url)
        settings = Settings(
            database_url=postgres.url, redis_url=redis_server.url, data_dir=base / "data"
        )
        key = make_key(postgres.url)
        with TestClient(
            create_app(settings), raise_server_exceptions=False, headers=bearer(key)
        ) as client:
            yield client
    finally:
        redis_server.stop()
        postgres.stop()


@pytest.fixture(scope="module")
def recording_id(client: TestClient, corpus: Path) -> str:
    sample = corpus / "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d"
    with open(sample, "rb") as file:
        uploaded = client.post("/v1/recordings", files={"file": (sample.name, file)})
    assert uploaded.status_code == 201, uploaded.text
    return str(uploaded.json()["id"])


def _ask(client: TestClient, recording_id: str, **headers: str) -> dict[str, object]:
    pair = {"reference_id": recording_id, "candidate_id": recording_id}
    created = client.post("/v1/comparisons", json=pair, headers=headers)
    assert created.status_code == 202, created.text
    assert created.headers["location"] == f"/v1/comparisons/{created.json()['id']}"
    body: dict[str, object] = created.json()
    return body


def test_the_hot_routes_are_direct_and_the_listing_is_not() -> None:
    kinds = {
        (route.path, method): isinstance(route, DirectRoute)
        for route in comparisons.router.routes
        if isinstance(route, APIRoute)
        for method in route.methods
    }
    assert kinds == {
        ("/v1/comparisons", "POST"): True,
        ("/v1/comparisons/{comparison_id}", "GET"): True,
        ("/v1/comparisons", "GET"): False,
    }


def test_a_comparison_reads_the_same_by_any_spelling_of_its_id(
    client: TestClient, recording_id: str
) -> None:
    created = _ask(client, recording_id)
    comparison_id = uuid.UUID(str(created["id"]))
    canonical = client.get(f"/v1/comparisons/{comparison_id}")  # direct
    upper = client.get(f"/v1/comparisons/{str(comparison_id).upper()}")  # direct
    # Without hyphens: only pydantic's validation takes it (the FastAPI path).
    plain_hex = client.get(f"/v1/comparisons/{comparison_id.hex}")
    for answer in (canonical, upper, plain_hex):
        assert answer.status_code == 200, answer.text
        assert answer.headers["content-type"] == "application/json"
        assert "preference-applied" not in answer.headers
    assert canonical.content == upper.content == plain_hex.content
    assert canonical.json()["id"] == str(comparison_id)
    assert canonical.json()["status"] == "queued"


def test_a_wait_is_applied_on_the_direct_path_as_before(
    client: TestClient, recording_id: str
) -> None:
    comparison_id = _ask(client, recording_id)["id"]
    waited = client.get(f"/v1/comparisons/{comparison_id}", headers={"Prefer": "wait=0.2"})
    assert waited.status_code == 200, waited.text
    assert waited.headers["preference-applied"] == "wait=0.2"
    assert waited.json()["status"] == "queued"


def test_an_id_that_is_no_uuid_is_still_refused_naming_the_parameter(client: TestClient) -> None:
    # Looks canonical to a careless check (underscores pass int(_, 16)): FastAPI refuses it.
    for wrong in ("not-a-uuid", "0000000_-0000-0000-0000-000000000000"):
        answer = client.get(f"/v1/comparisons/{wrong}")
        assert answer.status_code == 422, answer.text
        assert answer.headers["content-type"] == "application/problem+json"
        problem = answer.json()
        assert problem["status"] == 422
        assert [error["field"] for error in problem["errors"]] == ["comparison_id"]
        assert [error["in"] for error in problem["errors"]] == ["path"]


def test_an_unknown_comparison_is_a_404_problem(client: TestClient) -> None:
    missing = uuid.uuid4()
    answer = client.get(f"/v1/comparisons/{missing}")
    assert answer.status_code == 404
    assert answer.headers["content-type"] == "application/problem+json"
    assert answer.json()["code"] == "comparison_not_found"
    assert answer.json()["instance"] == f"/v1/comparisons/{missing}"


def test_idempotency_keys_work_and_are_checked_on_the_direct_path(
    client: TestClient, recording_id: str
) -> None:
    key = uuid.uuid4().hex
    first = _ask(client, recording_id, **{"Idempotency-Key": key})
    pair = {"reference_id": recording_id, "candidate_id": recording_id}
    again = client.post("/v1/comparisons", json=pair, headers={"Idempotency-Key": key})
    assert again.status_code == 202
    assert again.headers["idempotent-replayed"] == "true"
    assert again.json() == first
    refused = client.post("/v1/comparisons", json=pair, headers={"Idempotency-Key": "x" * 300})
    assert refused.status_code == 422
    assert refused.json()["errors"][0]["field"] == "Idempotency-Key"
    assert refused.json()["errors"][0]["in"] == "header"


def test_a_dependency_override_is_honoured_as_fastapi_honours_it(
    client: TestClient, recording_id: str
) -> None:
    comparison_id = _ask(client, recording_id)["id"]
    app = client.app
    # Another tenant for every request: the direct path, which would take the
    # key's tenant from the gate, must step aside and let FastAPI apply it.
    app.dependency_overrides[require_tenant] = uuid.uuid4  # type: ignore[attr-defined]
    try:
        answer = client.get(f"/v1/comparisons/{comparison_id}")
    finally:
        app.dependency_overrides.clear()  # type: ignore[attr-defined]
    assert answer.status_code == 404, answer.text
    assert client.get(f"/v1/comparisons/{comparison_id}").status_code == 200
