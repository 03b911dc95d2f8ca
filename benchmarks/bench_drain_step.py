"""A drain's step between comparisons: the announcement and the next pop, two round trips or one.

    python benchmarks/bench_drain_step.py [--steps 2000] [--rounds 9]

Starts a redis-server (as the tests do), subscribes a listener to the channel
the API listens to (read by a thread, so that Redis delivers every
announcement, as it does to the API), and times, in alternating rounds, what
the worker's child does between two comparisons of a drain:

* ``two``: ``announce_finished`` (a PUBLISH), then ``DrainSlot.next()`` (an
  EVALSHA): what a drain did before the announcement went into the script;
* ``one``: ``DrainSlot.next(finished)``: the PUBLISH inside the pop's script.

Per step: the calling thread's CPU (``thread_time``: the child's share),
redis-server's CPU (``INFO cpu``) and its read events (``INFO stats``
``total_reads_processed``: the round trips), medians over the rounds, and the
ratio of one to two. In process on its own, without the service's
contention: PERF.md's in-situ numbers of the same calls are ~1.7x these.

Not part of the test suite: it asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import redis

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from broker.drain import PENDING_KEY, SLOTS_KEY, DrainSlot
from broker.queue import FINISHED_CHANNEL, announce_finished
from devstack.servers import start_redis


def _redis_cpu_s(client: redis.Redis) -> float:
    cpu = client.info("cpu")
    return float(cpu["used_cpu_user"]) + float(cpu["used_cpu_sys"])


def _reads(client: redis.Redis) -> int:
    return int(client.info("stats")["total_reads_processed"])


def _listen(url: str, ready: threading.Event, stop: threading.Event, heard: list[int]) -> None:
    """The API's part: hear every announcement (counted)."""
    client = redis.Redis.from_url(url)
    pubsub = client.pubsub()
    pubsub.subscribe(FINISHED_CHANNEL)
    while not stop.is_set():
        message = pubsub.get_message(timeout=0.05)
        if message is None:
            continue
        if message["type"] == "subscribe":
            ready.set()
        elif message["type"] == "message":
            heard[0] += 1
    pubsub.close()
    client.close()


def _two(slot: DrainSlot, client: redis.Redis) -> Callable[[str | None], str | None]:
    def step(finished: str | None) -> str | None:
        if finished is not None:
            announce_finished(client, finished)
        return slot.next()

    return step


def _one(slot: DrainSlot, client: redis.Redis) -> Callable[[str | None], str | None]:
    def step(finished: str | None) -> str | None:
        return slot.next(finished)

    return step


def _round(
    client: redis.Redis,
    make: Callable[[DrainSlot, redis.Redis], Callable[[str | None], str | None]],
    steps: int,
) -> tuple[float, float, float]:
    """Per step: this thread's CPU (ms), redis-server's CPU (ms), Redis's read events."""
    client.delete(PENDING_KEY, SLOTS_KEY)
    client.lpush(PENDING_KEY, *[str(uuid.uuid4()) for _ in range(steps)])
    slot = DrainSlot(client, uuid.uuid4().hex, slot_ttl_s=60.0)
    step = make(slot, client)
    step(None)  # the first pop: nothing to announce yet, and the script known to Redis
    redis_before, reads_before = _redis_cpu_s(client), _reads(client)
    began = time.thread_time()
    finished = step(None)
    while finished is not None:
        finished = step(finished)
    used = time.thread_time() - began
    redis_used = _redis_cpu_s(client) - redis_before
    # The two INFO calls of the measurement itself are read events too.
    reads = _reads(client) - reads_before - 2
    return used / steps * 1000, redis_used / steps * 1000, reads / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="comparisons per round")
    parser.add_argument("--rounds", type=int, default=9, help="rounds of each variant")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="c3dsim-drain-step-") as base:
        handle = start_redis(Path(base))
        client = redis.Redis.from_url(handle.url)
        ready, stop, heard = threading.Event(), threading.Event(), [0]
        listener = threading.Thread(target=_listen, args=(handle.url, ready, stop, heard))
        listener.start()
        # Each round announces one fewer than it pops (the first pop follows no comparison).
        expected = 2 * args.rounds * (args.steps - 1)
        try:
            if not ready.wait(10):
                raise RuntimeError("the listener did not subscribe")
            results: dict[str, list[tuple[float, float, float]]] = {"two": [], "one": []}
            for _ in range(args.rounds):
                for name, make in (("two", _two), ("one", _one)):
                    results[name].append(_round(client, make, args.steps))
            deadline = time.monotonic() + 10
            while heard[0] < expected and time.monotonic() < deadline:
                time.sleep(0.05)
        finally:
            stop.set()
            listener.join(10)
            client.close()
            handle.stop()
    medians = {
        name: [statistics.median(r[i] for r in rounds) for i in range(3)]
        for name, rounds in results.items()
    }
    print(f"{args.rounds} rounds of {args.steps} steps each, alternating; medians per step")
    for name, (child_ms, redis_ms, reads) in medians.items():
        print(
            f"{name:4} caller CPU {child_ms * 1000:6.1f} us, redis-server CPU "
            f"{redis_ms * 1000:6.1f} us, {reads:.2f} read events"
        )
    one, two = medians["one"], medians["two"]
    print(
        f"one / two: caller x{one[0] / two[0]:.2f}, redis-server x{one[1] / two[1]:.2f}, "
        f"read events x{one[2] / two[2]:.2f}"
    )
    print(f"announcements heard by the listener: {heard[0]} of {expected}")


if __name__ == "__main__":
    main()
