"""Must-show 1: a worker killed (SIGKILL, pool and all) mid-comparison; a new one finishes it once.

The comparison is caught mid-run honestly: the test holds a lock on
``comparison_results``, so the task claims the row (``running``, committed),
computes, and then waits to write its result. The whole worker is killed
there; its message stays unacknowledged in Redis (for the visibility timeout),
so only the sweeper can bring the comparison back: past the longest run it
puts the row back to ``queued`` and publishes it again (or a message it
published earlier, while the row was still queued, claims the overdue row).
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
        # The new worker ran it: the killed one never finished it. Which message it ran
        # is not asserted: the sweeper's, published once the row is overdue, or one the
        # sweeper published while the row was still queued (a loaded machine's slow
        # worker start lets STUCK_QUEUED_AFTER_S pass first), which claims the row
        # once it has been running longer than any run may.
        finished = stack.wait_for_log(
            "worker",
            lambda r: (
                r.get("msg") == "comparison finished" and r.get("comparison_id") == comparison_id
            ),
        )
        assert [r.get("status") for r in finished] == ["succeeded"], finished
