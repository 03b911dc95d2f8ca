"""Must-show 1: a worker killed (SIGKILL, pool and all) mid-comparison; a new one finishes it once.

The comparison is caught mid-run honestly: the test holds a lock on
``comparison_results``, so the task claims the row (``running``, committed),
computes, and then waits to write its result. The whole worker is killed
there; its message stays unacknowledged in Redis (for the visibility timeout),
so only the sweeper can bring the comparison back: past the task time limit
it puts the row back to ``queued`` and publishes it again.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.e2e.client import wait_for
from tests.e2e.stack import running_stack
from tests.faults.conftest import (
    FAST_RECOVERY,
    client_of,
    hold_result_writes,
    sql,
    status_of,
    upload_pair,
    wait_until_writing,
)

pytestmark = pytest.mark.timeout(180)


def test_a_comparison_whose_worker_is_killed_succeeds_exactly_once_on_a_new_worker(
    tmp_path: Path, corpus: Path
) -> None:
    with running_stack(tmp_path, env=FAST_RECOVERY) as stack, client_of(stack) as api:
        reference_id, candidate_id = upload_pair(api, corpus)
        with hold_result_writes(stack):
            posted = api.post(
                "/v1/comparisons",
                json={"reference_id": reference_id, "candidate_id": candidate_id},
            )
            assert posted.status_code == 202, posted.text
            comparison_id = posted.json()["id"]
            wait_until_writing(stack, comparison_id)
            stack.kill_worker()

        assert status_of(stack, comparison_id) == "running"
        stack.start_worker()
        final = wait_for(api, comparison_id, timeout_s=90)

        assert final["status"] == "succeeded", final
        results = sql(
            stack,
            "SELECT id, markers_compared FROM comparison_results WHERE comparison_id = %s",
            comparison_id,
        )
        assert len(results) == 1
        result_id, markers = results[0]
        marker_rows = sql(
            stack,
            "SELECT count(*), count(DISTINCT position) FROM comparison_markers "
            "WHERE result_id = %s",
            result_id,
        )[0]
        assert marker_rows == (markers, markers) and markers
        (attempts,) = sql(stack, "SELECT attempts FROM comparisons WHERE id = %s", comparison_id)[0]
        assert attempts == 2  # the killed run and the one that finished
        recovered = stack.wait_for_log(
            "worker", lambda r: r.get("msg") == "sweep" and r.get("recovered") == 1
        )
        assert recovered, "the new worker's sweeper did not recover the comparison"
