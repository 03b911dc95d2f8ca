"""Must-show 7: 20 concurrent clients post 500 comparisons; every one succeeds, once."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from tests.e2e.stack import Stack
from tests.faults.conftest import client_of, sql, upload_pair

pytestmark = pytest.mark.timeout(240)

CLIENTS = 20
COMPARISONS = 500


def test_500_comparisons_from_20_clients_all_succeed_none_lost_none_run_twice(
    stack: Stack, corpus: Path
) -> None:
    with client_of(stack) as api:
        pair = upload_pair(api, corpus)

    def post_share(share: int) -> list[str]:
        ids = []
        with client_of(stack) as client:
            for _ in range(share):
                response = client.post(
                    "/v1/comparisons", json={"reference_id": pair[0], "candidate_id": pair[1]}
                )
                assert response.status_code == 202, response.text
                ids.append(response.json()["id"])
        return ids

    with ThreadPoolExecutor(CLIENTS) as pool:
        shares = list(pool.map(post_share, [COMPARISONS // CLIENTS] * CLIENTS))
    ids = [i for share in shares for i in share]
    assert len(set(ids)) == COMPARISONS

    def finished() -> int:
        (count,) = sql(
            stack,
            "SELECT count(*) FROM comparisons WHERE id::text = ANY(%s) "
            "AND status IN ('succeeded', 'failed')",
            ids,
        )[0]
        return int(count)  # type: ignore[call-overload]

    deadline = time.monotonic() + 150
    while finished() < COMPARISONS and time.monotonic() < deadline:
        time.sleep(0.25)

    rows = sql(
        stack,
        "SELECT c.status, c.attempts, count(r.id), min(r.markers_compared), "
        "(SELECT count(*) FROM comparison_markers m WHERE m.result_id = min(r.id::text)::uuid) "
        "FROM comparisons c LEFT JOIN comparison_results r ON r.comparison_id = c.id "
        "WHERE c.id::text = ANY(%s) GROUP BY c.id",
        ids,
    )
    assert len(rows) == COMPARISONS
    summary: dict[tuple[object, ...], int] = {}
    for status, attempts, results, markers, marker_rows in rows:
        key = (status, attempts, results, markers == marker_rows)
        summary[key] = summary.get(key, 0) + 1
    assert summary == {("succeeded", 1, 1, True): COMPARISONS}
    assert stack.alive()
