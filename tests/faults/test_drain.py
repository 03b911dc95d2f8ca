"""A drain killed mid-run (its slot left in Redis) strands no comparison.

One worker process, one drain slot. The drain is caught mid-comparison
honestly (``hold_result_writes``: it waits on PostgreSQL's lock to write its
result); two more comparisons posted then find the slot held, so the API only
pushes their ids for that drain. Its pool child is SIGKILLed there: the slot
stays until it expires (``Settings.drain_slot_ttl_s``: 20 + 2 + 10 s here) and
no drain will ever pop those ids. The rows are queued in PostgreSQL, though:
the sweeper publishes them again after C3DSIM_STUCK_QUEUED_AFTER_S (2 s) and
the new child runs them; the killed one is back past the deadline (32 s).
Once the slot has expired, a new comparison gets a drain of its own again,
which pops the stale ids and finds them finished.
"""

from __future__ import annotations

import json
from pathlib import Path

import psutil
import pytest
import redis

from broker.drain import PENDING_KEY, SLOTS_KEY
from broker.queue import DRAIN_TASK
from tests.e2e.client import wait_for
from tests.e2e.stack import running_stack
from tests.faults.conftest import (
    FAST_RECOVERY,
    client_of,
    hold_result_writes,
    sql,
    status_of,
    until,
    upload_pair,
    wait_until_writing,
)

pytestmark = pytest.mark.timeout(240)


def test_comparisons_left_to_a_killed_drain_run_through_the_sweeper_then_the_slot_frees(
    tmp_path: Path, corpus: Path
) -> None:
    with (
        running_stack(tmp_path, env=FAST_RECOVERY, worker_concurrency=1) as stack,
        client_of(stack) as api,
    ):
        reference_id, candidate_id = upload_pair(api, corpus)
        pair = {"reference_id": reference_id, "candidate_id": candidate_id}
        queue = redis.Redis.from_url(stack.redis_url)
        with hold_result_writes(stack):
            first = api.post("/v1/comparisons", json=pair)
            assert first.status_code == 202, first.text
            running_id = first.json()["id"]
            wait_until_writing(stack, running_id)
            (token,) = queue.zrange(SLOTS_KEY, 0, -1)
            left = []
            for _ in range(2):
                posted = api.post("/v1/comparisons", json=pair)
                assert posted.status_code == 202, posted.text
                left.append(posted.json()["id"])
            # The slot is held, so no drain was published for these two: only their ids.
            assert queue.llen(PENDING_KEY) == 2
            tasks = [json.loads(m)["headers"]["task"] for m in queue.lrange("interactive", 0, -1)]
            assert DRAIN_TASK not in tasks, tasks
            (child,) = psutil.Process(stack.worker.pid).children()
            child.kill()
            child.wait(10)
        assert queue.zrange(SLOTS_KEY, 0, -1) == [token], "the killed drain's slot is left"
        assert status_of(stack, running_id) == "running"

        for comparison_id in left:
            assert wait_for(api, comparison_id, timeout_s=60)["status"] == "succeeded"
        republished = stack.wait_for_log(
            "worker", lambda r: r.get("msg") == "sweep" and r.get("republished", 0) >= 1
        )
        assert republished, "the sweeper did not publish the stranded comparisons again"
        # The killed comparison: back once past the deadline, run once more.
        final = wait_for(api, running_id, timeout_s=120)
        assert final["status"] == "succeeded", final
        (attempts,) = sql(stack, "SELECT attempts FROM comparisons WHERE id = %s", running_id)[0]
        assert attempts == 2

        # The slot expires (its TTL), and the next comparison gets a drain again.
        until(lambda: not queue.zrange(SLOTS_KEY, 0, -1) or _expired(queue), 60, "expired")
        fresh = api.post("/v1/comparisons", json=pair)
        assert fresh.status_code == 202, fresh.text
        assert wait_for(api, fresh.json()["id"], timeout_s=30)["status"] == "succeeded"
        until(lambda: queue.llen(PENDING_KEY) == 0, 10, "the stale ids popped")
        queue.close()


def _expired(queue: redis.Redis) -> bool:
    seconds, micros = queue.time()
    now_ms = seconds * 1000 + micros // 1000
    return all(score <= now_ms for _, score in queue.zrange(SLOTS_KEY, 0, -1, withscores=True))
