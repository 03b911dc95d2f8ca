"""What ``Prefer: wait`` requests hear of comparisons run in drains, on the real stack.

One worker process, so one drain slot: the comparisons run one drain after
another, in the order they were queued, and a small share
(``C3DSIM_DRAIN_MAX_COMPARISONS``) makes the drains hand on midway. A
subscriber on the channel the API listens to must hear each comparison once,
in that order; and MONITOR shows who published it: the drain's scripts in
Redis, in the same calls that pop the next id, release the slot or hand on
(one round trip per comparison, and one more per drain), never the worker's
Python on its own.
"""

from __future__ import annotations

import hashlib
import time
from pathlib import Path

import pytest
import redis

from broker.drain import _HAND_ON, _NEXT, SLOTS_KEY
from broker.queue import FINISHED_CHANNEL
from tests.e2e.client import keyed_client, make_key, wait_for
from tests.e2e.stack import running_stack
from tests.faults.conftest import hold_result_writes, upload_pair, wait_until_writing

COMPARISONS = 10
SHARE = 4

pytestmark = pytest.mark.timeout(240)


def test_each_comparison_a_drain_runs_is_announced_once_in_order_by_the_drains_own_step(
    tmp_path: Path, corpus: Path
) -> None:
    env = {"C3DSIM_DRAIN_MAX_COMPARISONS": str(SHARE)}
    with running_stack(tmp_path, env=env, worker_concurrency=1) as stack:
        key = make_key(stack.database_url)
        with keyed_client(stack.url, key) as api:
            reference_id, candidate_id = upload_pair(api, corpus)
            pair = {"reference_id": reference_id, "candidate_id": candidate_id}

            client = redis.Redis.from_url(stack.redis_url)
            pubsub = client.pubsub()
            pubsub.subscribe(FINISHED_CHANNEL)
            confirmed = pubsub.get_message(timeout=10)
            assert confirmed is not None and confirmed["type"] == "subscribe", confirmed
            # Known to Redis already, as after a worker's first drains: no call is
            # answered NOSCRIPT and sent again after a SCRIPT LOAD.
            for script in (_NEXT, _HAND_ON):
                client.script_load(script)
            with client.monitor() as monitor:  # type: ignore[no-untyped-call]
                client.echo("begin")
                ids = []
                # The first one caught writing its result, the others are
                # queued behind it: the drains' course is known (see below).
                with hold_result_writes(stack):
                    for _ in range(COMPARISONS):
                        posted = api.post("/v1/comparisons", json=pair)
                        assert posted.status_code == 202, posted.text
                        ids.append(posted.json()["id"])
                        if len(ids) == 1:
                            wait_until_writing(stack, ids[0])
                for comparison_id in ids:
                    assert wait_for(api, comparison_id, timeout_s=120)["status"] == "succeeded"
                # The last announcement comes in the script call after the last
                # commit, which the polls above may have seen first.
                heard = [_next_heard(pubsub) for _ in ids]
                # Then nothing more: an end mark, published now, is the next thing heard.
                client.publish(FINISHED_CHANNEL, "end")
                assert _next_heard(pubsub) == "end"
                client.echo("end")
                commands = []
                while not monitor.next_command()["command"].startswith("ECHO begin"):
                    pass
                while not (command := monitor.next_command())["command"].startswith("ECHO end"):
                    who = f"{command['client_address']}:{command.get('client_port')}"
                    commands.append((who, command["command"].split()))
            pubsub.close()
            client.close()

    # Once each, in the order queued.
    assert heard == ids
    # (Celery's worker publishes heartbeats on channels of its own.)
    published = [
        (who, words[2]) for who, words in commands if words[:2] == ["PUBLISH", FINISHED_CHANNEL]
    ]
    assert published[:-1] == [("lua:", comparison_id) for comparison_id in ids], published
    # The drains' script calls, all from the worker's child: a pop per
    # comparison, plus one that ends each drain. Ten in shares of four: the
    # first drain pops 1-4 and hands on with 4's announcement, the second pops
    # 5-8 and hands on, the third pops 9 and 10, then pops nothing and
    # releases the slot (in Lua, a ZREM) with 10's.
    scripts = {
        hashlib.sha1(text.encode()).hexdigest(): name
        for name, text in (("next", _NEXT), ("hand_on", _HAND_ON))
    }
    calls = [(who, scripts.get(words[1])) for who, words in commands if words[0] == "EVALSHA"]
    (child,) = {who for who, script in calls if script is not None}
    # Nothing but these calls: no PUBLISH of its own. (The child's connection
    # opens at its first call, with a handshake: HELLO, perhaps CLIENT SETINFO.)
    from_child = [words for who, words in commands if who == child]
    while from_child[0][0] in ("HELLO", "CLIENT"):
        from_child.pop(0)
    assert [scripts.get(words[1], " ".join(words)) for words in from_child] == (
        ["next"] * 4 + ["hand_on"] + ["next"] * 4 + ["hand_on"] + ["next"] * 3
    )
    releases = [words for who, words in commands if who == "lua:" and words[0] == "ZREM"]
    assert [words[1] for words in releases] == [SLOTS_KEY]


def _next_heard(pubsub: redis.client.PubSub) -> str:
    deadline = time.monotonic() + 30.0  # a liveness bound
    while (left := deadline - time.monotonic()) > 0:
        message = pubsub.get_message(timeout=left)
        if message is not None and message["type"] == "message":
            data: bytes = message["data"]
            return data.decode()
    raise AssertionError("no announcement")
