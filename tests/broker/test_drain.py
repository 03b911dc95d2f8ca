"""The drain protocol (``broker.drain``) on a real redis-server, step by step, and its loop.

The API's script and a drain's are each atomic in Redis, so the only
interleavings are orders of whole steps: the tests drive those orders one by
one (no sleeping, no threads) and check that every pushed id is popped, that
no more drains than slots are published, and where a continuation goes. Then
what a subscriber on the API's channel hears of a drain's comparisons, and
what the drain sends Redis (MONITOR) for them.
"""

from __future__ import annotations

import base64
import json
import random
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import redis
from celery.exceptions import SoftTimeLimitExceeded

from broker.drain import (
    PENDING_KEY,
    SLOTS_KEY,
    DrainSlot,
    drain,
    publish_comparison_sync,
)
from broker.queue import (
    BATCH_QUEUE,
    DRAIN_TASK,
    FINISHED_CHANNEL,
    INTERACTIVE_QUEUE,
    task_message,
)
from devstack.servers import free_port, start_redis

TTL_S = 60.0


@pytest.fixture
def client(tmp_path: Path) -> Iterator[redis.Redis]:
    handle = start_redis(tmp_path, port=free_port())
    connection = redis.Redis.from_url(handle.url)
    try:
        yield connection
    finally:
        connection.close()
        handle.stop()


def _publish(client: redis.Redis, comparison_id: str, *, slots: int = 1) -> bool:
    return publish_comparison_sync(client, comparison_id, slots=slots, slot_ttl_s=TTL_S)


def _take_drain(client: redis.Redis, queue: str = INTERACTIVE_QUEUE) -> DrainSlot:
    """The oldest drain message on ``queue``, as the worker would start it."""
    raw = client.rpop(queue)
    assert isinstance(raw, bytes), f"no message on {queue}"
    message = json.loads(raw)
    assert message["headers"]["task"] == DRAIN_TASK
    (token,) = json.loads(base64.b64decode(message["body"]))[0]
    return DrainSlot(client, token, slot_ttl_s=TTL_S)


def _drain_all(slot: DrainSlot) -> list[str]:
    popped = []
    while (found := slot.next()) is not None:
        popped.append(found)
    return popped


def test_an_id_committed_while_the_slot_is_held_is_popped_before_the_drain_lets_go(
    client: redis.Redis,
) -> None:
    assert _publish(client, "a")
    drain = _take_drain(client)
    assert drain.next() == "a"
    # The drain is running "a": its slot is held, so the API publishes nothing.
    assert not _publish(client, "b")
    assert client.llen(INTERACTIVE_QUEUE) == 0
    # The drain's last look at the list still sees "b"; only the look after releases.
    assert drain.next() == "b"
    assert client.zscore(SLOTS_KEY, drain.token) is not None
    assert drain.next() is None
    assert client.zcard(SLOTS_KEY) == 0


def test_an_id_committed_just_after_the_drain_found_nothing_gets_a_new_drain(
    client: redis.Redis,
) -> None:
    assert _publish(client, "a")
    drain = _take_drain(client)
    assert drain.next() == "a"
    assert drain.next() is None  # empty: released in the same step
    # The API's script runs now: the slot is free, so it publishes a drain.
    assert _publish(client, "b")
    assert _drain_all(_take_drain(client)) == ["b"]


def test_every_id_is_run_once_whatever_the_order_of_the_steps(client: redis.Redis) -> None:
    """Random orders of API publishes and drain steps, three slots: nothing stranded."""
    shuffle = random.Random(20261217)
    slots = 3
    for _ in range(30):
        client.flushall()
        to_publish = [str(uuid.uuid4()) for _ in range(shuffle.randint(1, 40))]
        published: list[str] = []
        drains: list[DrainSlot] = []
        popped: list[str] = []
        most_drains = 0
        while to_publish or drains or client.llen(INTERACTIVE_QUEUE):
            most_drains = max(most_drains, len(drains) + client.llen(INTERACTIVE_QUEUE))
            step = shuffle.random()
            if to_publish and step < 0.4:
                published.append(to_publish.pop())
                _publish(client, published[-1], slots=slots)
            elif client.llen(INTERACTIVE_QUEUE) and step < 0.6:
                drains.append(_take_drain(client))
            elif drains:
                drain = shuffle.choice(drains)
                found = drain.next()
                if found is None:
                    drains.remove(drain)
                else:
                    popped.append(found)
        assert sorted(popped) == sorted(published)
        assert client.llen(PENDING_KEY) == 0 and client.zcard(SLOTS_KEY) == 0
        assert most_drains <= slots


def test_no_more_drains_than_slots_are_published(client: redis.Redis) -> None:
    published = [_publish(client, str(i), slots=2) for i in range(5)]
    assert published == [True, True, False, False, False]
    assert client.llen(INTERACTIVE_QUEUE) == 2 and client.zcard(SLOTS_KEY) == 2
    # Two drains between them run all five.
    first, second = _take_drain(client), _take_drain(client)
    assert sorted([*_drain_all(first), *_drain_all(second)]) == ["0", "1", "2", "3", "4"]


def test_a_killed_drains_slot_is_free_again_once_it_expires(client: redis.Redis) -> None:
    assert _publish(client, "a")
    killed = _take_drain(client)
    assert killed.next() == "a"
    # Killed mid-run: its slot stays, so ids pushed now wait (the sweeper's, meanwhile).
    assert not _publish(client, "b")
    # Its expiry passes (Redis's clock is the judge: the score is set in the past).
    client.zadd(SLOTS_KEY, {killed.token: 0})
    assert _publish(client, "c")
    assert _drain_all(_take_drain(client)) == ["b", "c"]


def test_a_drain_hands_on_behind_the_oldest_batch_message_when_batches_wait(
    client: redis.Redis,
) -> None:
    batch = [task_message("c3dsim.run_batch_item", [f"item-{i}"], BATCH_QUEUE) for i in range(3)]
    for message in batch:
        client.lpush(BATCH_QUEUE, message)
    assert _publish(client, "a")
    drain = _take_drain(client)
    assert drain.hand_on() == BATCH_QUEUE
    # What a worker pops next: the oldest batch item, then the drain, then the rest.
    assert client.rpop(BATCH_QUEUE) == batch[0]
    continuation = _take_drain(client, BATCH_QUEUE)
    assert continuation.token == drain.token
    assert [client.rpop(BATCH_QUEUE) for _ in range(2)] == batch[1:]
    # It kept the slot: the API still publishes no second drain, and it runs "a".
    assert not _publish(client, "b")
    assert _drain_all(continuation) == ["a", "b"]


def test_with_no_batch_waiting_a_drain_hands_on_to_the_interactive_queue(
    client: redis.Redis,
) -> None:
    assert _publish(client, "a")
    drain = _take_drain(client)
    assert drain.hand_on() == INTERACTIVE_QUEUE
    assert _take_drain(client).token == drain.token
    assert client.llen(BATCH_QUEUE) == 0


def _runner(ran: list[uuid.UUID], overruns: set[uuid.UUID]) -> Callable[[uuid.UUID], None]:
    """A stand-in for the per-id task's body: notes the id, or overruns its soft limit."""

    def run(comparison_id: uuid.UUID) -> None:
        ran.append(comparison_id)
        if comparison_id in overruns:
            raise SoftTimeLimitExceeded()

    return run


def test_a_drain_runs_its_share_then_hands_on_and_the_continuation_runs_the_rest(
    client: redis.Redis,
) -> None:
    ids = [uuid.uuid4() for _ in range(7)]
    for comparison_id in ids:
        _publish(client, str(comparison_id))
    ran: list[uuid.UUID] = []
    first = _take_drain(client)
    run = _runner(ran, set())
    assert drain(first, run, max_comparisons=3, max_s=60.0) == "handed on to interactive"
    assert ran == ids[:3]
    assert drain(_take_drain(client), run, max_comparisons=3, max_s=60.0).startswith("handed on")
    assert drain(_take_drain(client), run, max_comparisons=3, max_s=60.0) == "drained"
    assert ran == ids  # oldest first, each once
    assert client.zcard(SLOTS_KEY) == 0 and client.llen(INTERACTIVE_QUEUE) == 0


def test_a_soft_time_limit_ends_the_drain_after_that_comparison_and_the_rest_run_on(
    client: redis.Redis,
) -> None:
    ids = [uuid.uuid4() for _ in range(4)]
    for comparison_id in ids:
        _publish(client, str(comparison_id))
    ran: list[uuid.UUID] = []
    run = _runner(ran, {ids[1]})
    outcome = drain(_take_drain(client), run, max_comparisons=16, max_s=60.0)
    assert outcome == "time limit; handed on to interactive"
    assert ran == ids[:2]  # nothing more in the task whose limit fired
    # A fresh task (fresh limits), the same slot, takes the rest.
    assert drain(_take_drain(client), run, max_comparisons=16, max_s=60.0) == "drained"
    assert ran == ids


def test_a_comparison_that_raises_does_not_stop_the_drain(client: redis.Redis) -> None:
    ids = [uuid.uuid4() for _ in range(3)]
    for comparison_id in ids:
        _publish(client, str(comparison_id))
    ran: list[uuid.UUID] = []

    def run(comparison_id: uuid.UUID) -> None:
        ran.append(comparison_id)
        if comparison_id == ids[0]:
            raise RuntimeError("an internal error, recorded by the run itself")

    assert drain(_take_drain(client), run, max_comparisons=16, max_s=60.0) == "drained"
    assert ran == ids


# The announcements: what a ``Prefer: wait`` request's listener hears of a drain.


# A liveness bound, generous: an announcement is on its way when it is awaited.
_LIVENESS_S = 10.0


@pytest.fixture
def heard(client: redis.Redis) -> Iterator[redis.client.PubSub]:
    """A subscriber on the channel the API listens to, subscribed before anything runs."""
    pubsub = client.pubsub()
    pubsub.subscribe(FINISHED_CHANNEL)
    # Confirmed: every announcement from now on reaches it (as the API's listener waits).
    confirmed = pubsub.get_message(timeout=_LIVENESS_S)
    assert confirmed is not None and confirmed["type"] == "subscribe", confirmed
    try:
        yield pubsub
    finally:
        pubsub.close()


def _next_heard(pubsub: redis.client.PubSub) -> str:
    deadline = time.monotonic() + _LIVENESS_S
    while (left := deadline - time.monotonic()) > 0:
        message = pubsub.get_message(timeout=left)
        if message is not None and message["type"] == "message":
            data = message["data"]
            return data.decode() if isinstance(data, bytes) else str(data)
    raise AssertionError("no announcement")


def _all_heard(client: redis.Redis, pubsub: redis.client.PubSub) -> list[str]:
    """Everything announced so far: read up to an end mark published now, behind it."""
    client.publish(FINISHED_CHANNEL, "end")
    found = []
    while (announced := _next_heard(pubsub)) != "end":
        found.append(announced)
    return found


def _announcing_runner(
    client: redis.Redis, pubsub: redis.client.PubSub, ran: list[tuple[uuid.UUID, list[str]]]
) -> Callable[[uuid.UUID], None]:
    """Notes each id it runs with what was announced since the previous one ran.

    Noted, not asserted here: the drain logs a run's exception and goes on.
    """

    def run(comparison_id: uuid.UUID) -> None:
        ran.append((comparison_id, _all_heard(client, pubsub)))

    return run


def _announced_just_before_each(ids: list[uuid.UUID]) -> list[tuple[uuid.UUID, list[str]]]:
    """What a drain running ``ids`` in order must have announced before each one ran."""
    return [(comparison_id, [str(i) for i in ids[:k][-1:]]) for k, comparison_id in enumerate(ids)]


def _queue(client: redis.Redis, count: int) -> list[uuid.UUID]:
    ids = [uuid.uuid4() for _ in range(count)]
    for comparison_id in ids:
        _publish(client, str(comparison_id))
    return ids


def test_each_comparison_a_drain_ran_is_announced_once_before_the_next_runs_and_the_last_on_release(
    client: redis.Redis, heard: redis.client.PubSub
) -> None:
    ids = _queue(client, 5)
    ran: list[tuple[uuid.UUID, list[str]]] = []
    run = _announcing_runner(client, heard, ran)
    assert drain(_take_drain(client), run, max_comparisons=16, max_s=60.0) == "drained"
    assert ran == _announced_just_before_each(ids)
    # The last one, by the pop that found the list empty and released the slot.
    assert _all_heard(client, heard) == [str(ids[-1])]
    assert client.zcard(SLOTS_KEY) == 0


def test_the_comparison_before_a_hand_on_is_announced_by_it(
    client: redis.Redis, heard: redis.client.PubSub
) -> None:
    ids = _queue(client, 5)
    ran: list[tuple[uuid.UUID, list[str]]] = []
    run = _announcing_runner(client, heard, ran)
    first = _take_drain(client)
    assert drain(first, run, max_comparisons=3, max_s=60.0) == "handed on to interactive"
    assert ran == _announced_just_before_each(ids[:3])
    assert _all_heard(client, heard) == [str(ids[2])]
    # The continuation has nothing of the first drain's to announce: it starts afresh.
    ran.clear()
    assert drain(_take_drain(client), run, max_comparisons=3, max_s=60.0) == "drained"
    assert ran == _announced_just_before_each(ids[3:])
    assert _all_heard(client, heard) == [str(ids[4])]


def test_a_comparison_that_overran_its_soft_limit_is_announced_by_the_hand_on(
    client: redis.Redis, heard: redis.client.PubSub
) -> None:
    ids = _queue(client, 4)
    announced: list[str] = []

    def run(comparison_id: uuid.UUID) -> None:
        announced.extend(_all_heard(client, heard))
        if comparison_id == ids[1]:
            raise SoftTimeLimitExceeded()

    outcome = drain(_take_drain(client), run, max_comparisons=16, max_s=60.0)
    assert outcome == "time limit; handed on to interactive"
    assert announced == [str(ids[0])]
    assert _all_heard(client, heard) == [str(ids[1])]


def test_a_comparison_that_raised_is_announced_by_the_next_pop(
    client: redis.Redis, heard: redis.client.PubSub
) -> None:
    ids = _queue(client, 3)
    announced: list[str] = []

    def run(comparison_id: uuid.UUID) -> None:
        announced.extend(_all_heard(client, heard))
        if comparison_id == ids[0]:
            raise RuntimeError("an internal error, recorded by the run itself")

    assert drain(_take_drain(client), run, max_comparisons=16, max_s=60.0) == "drained"
    announced.extend(_all_heard(client, heard))
    assert announced == [str(i) for i in ids]


def test_a_drain_stopped_by_an_exception_not_a_comparisons_still_announces_that_comparison(
    client: redis.Redis, heard: redis.client.PubSub
) -> None:
    ids = _queue(client, 3)

    def run(comparison_id: uuid.UUID) -> None:
        if comparison_id == ids[1]:
            raise SystemExit("the worker is shutting down")

    with pytest.raises(SystemExit):
        drain(_take_drain(client), run, max_comparisons=16, max_s=60.0)
    assert _all_heard(client, heard) == [str(ids[0]), str(ids[1])]


def test_a_drain_costs_one_round_trip_to_redis_per_comparison_and_publishes_nothing_itself(
    client: redis.Redis,
) -> None:
    # The scripts known to Redis already, so that no call is answered NOSCRIPT and sent again.
    _queue(client, 1)
    drain(_take_drain(client), lambda _: None, max_comparisons=16, max_s=60.0)
    _queue(client, 1)
    _take_drain(client).hand_on()
    client.delete(PENDING_KEY, SLOTS_KEY, INTERACTIVE_QUEUE)

    ids = _queue(client, 7)
    slot = _take_drain(client)
    with client.monitor() as monitor:  # type: ignore[no-untyped-call]
        client.echo("begin")
        assert drain(slot, lambda _: None, max_comparisons=4, max_s=60.0).startswith("handed")
        assert drain(_take_drain(client), lambda _: None, max_comparisons=4, max_s=60.0) == (
            "drained"
        )
        client.echo("end")
        commands: list[tuple[str, str]] = []
        while not (command := monitor.next_command())["command"].startswith("ECHO begin"):
            pass
        while not (command := monitor.next_command())["command"].startswith("ECHO end"):
            commands.append((command["client_type"], command["command"]))
    from_the_client = [text.split()[0].upper() for kind, text in commands if kind != "lua"]
    # The test's own RPOP of the continuation's message aside: four pops and the
    # hand-on, then three pops and the empty one that released the slot.
    assert from_the_client == ["EVALSHA"] * 5 + ["RPOP"] + ["EVALSHA"] * 4
    published = [text.split()[2] for kind, text in commands if text.startswith("PUBLISH ")]
    assert published == [str(i) for i in ids]
    assert all(kind == "lua" for kind, text in commands if text.startswith("PUBLISH "))


def test_the_comparison_that_ran_past_the_drains_time_share_is_announced_by_the_hand_on(
    client: redis.Redis, heard: redis.client.PubSub
) -> None:
    ids = _queue(client, 3)
    max_s = 0.05

    def run(comparison_id: uuid.UUID) -> None:
        time.sleep(max_s)  # past the share: the drain hands on after this one

    outcome = drain(_take_drain(client), run, max_comparisons=16, max_s=max_s)
    assert outcome == "handed on to interactive"
    assert _all_heard(client, heard) == [str(ids[0])]
    assert client.llen(PENDING_KEY) == 2
