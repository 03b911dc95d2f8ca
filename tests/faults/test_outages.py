"""Must-show 2: Redis stopped, then PostgreSQL restarted, under a running API and worker.

Redis down: the worker survives losing it mid-task (kombu would make it exit:
``broker.transport``); a comparison is still accepted (202) and stored as ``queued``;
its message is lost, and once Redis is back (same port, same append-only
file) the sweeper publishes it again. PostgreSQL down: requests answer 503
problem+json, and once it is back everything works and every comparison
accepted before the outage ends ``succeeded``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.e2e.client import assert_problem, wait_for
from tests.e2e.stack import Stack, running_stack
from tests.faults.conftest import (
    FAST_RECOVERY,
    client_of,
    hold_result_writes,
    sql,
    upload_pair,
    wait_until_writing,
)

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def outage_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with running_stack(tmp_path_factory.mktemp("outages"), env=FAST_RECOVERY) as stack:
        yield stack


@pytest.fixture(scope="module")
def api(outage_stack: Stack) -> Iterator[httpx.Client]:
    with client_of(outage_stack) as client:
        yield client


@pytest.fixture(scope="module")
def pair(api: httpx.Client, corpus: Path) -> tuple[str, str]:
    return upload_pair(api, corpus)


def _post(api: httpx.Client, pair: tuple[str, str]) -> httpx.Response:
    return api.post("/v1/comparisons", json={"reference_id": pair[0], "candidate_id": pair[1]})


def _one_result_each(stack: Stack, ids: list[str]) -> None:
    rows = sql(
        stack,
        "SELECT c.id::text, c.status, count(r.id) FROM comparisons c "
        "LEFT JOIN comparison_results r ON r.comparison_id = c.id "
        "WHERE c.id::text = ANY(%s) GROUP BY c.id",
        ids,
    )
    assert sorted(rows) == sorted((i, "succeeded", 1) for i in ids)


def test_comparisons_posted_while_redis_is_down_are_stored_and_all_complete_once_it_is_back(
    outage_stack: Stack, api: httpx.Client, pair: tuple[str, str]
) -> None:
    assert wait_for(api, _post(api, pair).json()["id"])["status"] == "succeeded"

    # One comparison is mid-run when Redis goes: its message is unacknowledged.
    with hold_result_writes(outage_stack):
        running = _post(api, pair).json()["id"]
        wait_until_writing(outage_stack, running)
        outage_stack.stop_redis()
    ids = [running]
    for _ in range(4):
        response = _post(api, pair)
        assert response.status_code == 202, response.text
        ids.append(response.json()["id"])
    stored = sql(outage_stack, "SELECT status FROM comparisons WHERE id::text = ANY(%s)", ids)
    assert sorted(status for (status,) in stored) == ["queued"] * 4 + ["succeeded"]
    assert api.get("/readyz").status_code == 503

    outage_stack.start_redis()
    for comparison_id in ids:
        assert wait_for(api, comparison_id, timeout_s=60)["status"] == "succeeded"
    _one_result_each(outage_stack, ids)
    assert outage_stack.alive()


def test_postgres_restarted_under_the_service_answers_503_meanwhile_and_loses_nothing(
    outage_stack: Stack, api: httpx.Client, pair: tuple[str, str]
) -> None:
    # Accepted just before the outage: some run before it, some are caught by it.
    before = []
    for _ in range(10):
        response = _post(api, pair)
        assert response.status_code == 202, response.text
        before.append(response.json()["id"])

    outage_stack.stop_postgres()
    try:
        assert_problem(_post(api, pair), 503)
        assert_problem(api.get(f"/v1/comparisons/{before[0]}"), 503)
        assert_problem(api.get("/v1/recordings"), 503)
        assert api.get("/readyz").status_code == 503
    finally:
        outage_stack.start_postgres()

    for comparison_id in before:
        assert wait_for(api, comparison_id, timeout_s=90)["status"] == "succeeded"
    after = _post(api, pair)
    assert after.status_code == 202, after.text
    assert wait_for(api, after.json()["id"])["status"] == "succeeded"
    _one_result_each(outage_stack, [*before, after.json()["id"]])
    assert outage_stack.alive()
