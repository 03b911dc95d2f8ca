"""Interactive comparisons under load: a few drain tasks instead of a message each.

A Celery message costs about 3 ms of CPU across the worker's parent (BRPOP,
the acks_late bookkeeping, the pipe to the child), the child and Redis: more
than the comparison itself. So the API does not publish one per comparison.
It pushes the comparison's id onto a plain Redis list (``PENDING_KEY``), and
publishes a *drain* task only when no drain will look at that list again. A
drain (``worker.drain``) pops ids and runs each exactly as ``run_comparison``
would, until the list is empty.

The slots. At most ``slots`` drains exist at once (the worker's concurrency):
each holds a member of the sorted set ``SLOTS_KEY`` (its token, the task's
argument), scored by when it expires. A member means "a drain with this token
is queued or running and will pop again before it exits". Members, not
numbered keys: the script that takes a slot must also push the task's message,
and Celery's body is base64 that Lua cannot write a slot number into; a token
chosen by the caller goes in the message it builds and in the set alike.

Three scripts, each atomic in Redis, make the protocol race-free:

* ``publish``: push the id; drop expired members; if fewer than ``slots``
  remain, add this token and push its drain message. Else push nothing: a
  drain that holds a slot has not yet popped for the last time.
* ``next``: announce the comparison the drain just ran, then pop the oldest id
  and refresh the token's expiry; or, if the list is empty, remove the token
  in the same step. An id pushed before that step is popped by it; one pushed
  after finds the slot free and publishes a drain. There is no moment between
  "found nothing" and "released" for an id to land in.
* ``hand_on``: a drain that ran its share (``drain_max_comparisons`` or
  ``drain_max_s``) announces the comparison it just ran, keeps its token and
  publishes its continuation. If batch messages wait, it goes just behind the
  oldest one, on the batch queue: a worker takes ``interactive`` before
  ``batch`` (kombu's "priority" order), so a continuation on the interactive
  queue would take the child back at once and a stream of interactive work
  would starve batches; this way the child runs one batch item, then the
  drain resumes. With no batch waiting it goes onto the interactive queue as
  usual.

The announcement. Each comparison's final status, once committed, is
published on ``FINISHED_CHANNEL`` for the API's requests that wait on it
(``Prefer: wait``; ``broker.queue.announce_finished``). A drain's run does not
publish it itself: the drain's next script call, which follows the run's
commit, does (a PUBLISH inside the script), so a comparison costs the child
one round trip to Redis, not two. Every way out of a comparison goes through
such a call, so no announcement is lost nor waits for more than that call:
the next comparison's pop, the empty pop that releases the slot, the hand-on
after the share or after a soft time limit. If the drain stops with a run's
announcement still unsent (Redis unreachable at that call, an exception that
is not a comparison's, such as the worker's shutdown), it is published on its
own on the way out; if that fails too it is lost, which costs a waiting
request at most its recheck (``api.completions``). A lost reply to a script
call may mean one announcement twice: harmless, it only says "read again".

What a lost drain costs. A drain child killed (the hard time limit, OOM)
leaves its token until it expires (``slot_ttl_s``: a little above the longest
a drain can run, refreshed at every pop) and its ids on the list. Their rows
are ``queued`` in PostgreSQL, the source of truth: the sweeper publishes them
again (``run_comparison`` by id) after ``C3DSIM_STUCK_QUEUED_AFTER_S``, and
the next drain to run pops the ids and finds them finished (a no-op claim).
The same holds if Redis loses the list.
"""

from __future__ import annotations

import logging
import time
import uuid
from collections.abc import Callable
from typing import Final

import redis
import redis.asyncio
from celery.exceptions import SoftTimeLimitExceeded

from broker.queue import (
    BATCH_QUEUE,
    DRAIN_TASK,
    FINISHED_CHANNEL,
    INTERACTIVE_QUEUE,
    announce_finished,
    task_message,
)

log = logging.getLogger("c3dsim.worker.drain")

# The ids of interactive comparisons waiting for a drain, oldest at the right.
PENDING_KEY: Final = "c3dsim:interactive:pending"
# The drains alive: token -> expiry (ms since the epoch, Redis's clock).
SLOTS_KEY: Final = "c3dsim:drain:interactive:slots"

# Redis's clock, not the callers': API and workers may run on other hosts.
_NOW_MS: Final = """
local clock = redis.call('TIME')
local now = tonumber(clock[1]) * 1000 + math.floor(tonumber(clock[2]) / 1000)
"""

# KEYS: pending, slots, interactive queue. ARGV: comparison id, token, message, slots, ttl ms.
# Returns 1 if it published a drain.
_PUBLISH: Final = f"""
redis.call('LPUSH', KEYS[1], ARGV[1])
{_NOW_MS}
redis.call('ZREMRANGEBYSCORE', KEYS[2], '-inf', now)
if redis.call('ZCARD', KEYS[2]) >= tonumber(ARGV[4]) then
    return 0
end
redis.call('ZADD', KEYS[2], now + tonumber(ARGV[5]), ARGV[2])
redis.call('LPUSH', KEYS[3], ARGV[3])
return 1
"""


def _announce(finished_arg: str) -> str:
    """Lua: publish the id in ``finished_arg`` (committed already), unless it is empty.

    The channel is not a key (pub/sub is outside the keyspace and its
    databases: the API hears it whatever database the URLs name), so it goes
    in the script's text. Redis allows PUBLISH in scripts since 2.6 (6.2 runs
    the tests, the redis:7 image production).
    """
    return f"""
if {finished_arg} ~= '' then
    redis.call('PUBLISH', '{FINISHED_CHANNEL}', {finished_arg})
end
"""


# KEYS: pending, slots. ARGV: token, ttl ms, the id just run or ''.
# Returns the oldest id, or nil (slot released).
_NEXT: Final = f"""
{_announce("ARGV[3]")}
local id = redis.call('RPOP', KEYS[1])
if not id then
    redis.call('ZREM', KEYS[2], ARGV[1])
    return false
end
{_NOW_MS}
-- Plain ZADD, not XX: a drain whose member expired (it waited long behind
-- busy children) takes it back rather than run without one.
redis.call('ZADD', KEYS[2], now + tonumber(ARGV[2]), ARGV[1])
return id
"""

# KEYS: slots, interactive queue, batch queue. ARGV: token, message, ttl ms,
# the id just run or ''. Returns the queue the continuation went to.
_HAND_ON: Final = f"""
{_announce("ARGV[4]")}
{_NOW_MS}
redis.call('ZADD', KEYS[1], now + tonumber(ARGV[3]), ARGV[1])
-- kombu pops a queue from the right: oldest batch message, then ours, then the rest.
local oldest = redis.call('RPOP', KEYS[3])
if not oldest then
    redis.call('LPUSH', KEYS[2], ARGV[2])
    return KEYS[2]
end
redis.call('RPUSH', KEYS[3], ARGV[2])
redis.call('RPUSH', KEYS[3], oldest)
return KEYS[3]
"""


def drain_message(token: str) -> bytes:
    """The drain task's Celery message for ``token`` (what ``send_task`` would push)."""
    return task_message(DRAIN_TASK, [token], INTERACTIVE_QUEUE)


def new_token() -> str:
    return uuid.uuid4().hex


async def publish_comparison_now(
    client: redis.asyncio.Redis, comparison_id: uuid.UUID, *, slots: int, slot_ttl_s: float
) -> bool:
    """Queue an interactive comparison, from an event loop. Only after its row is committed.

    Pushes the id, and a drain's message if no slot's drain will see it (whether
    it did is returned). One round trip: EVALSHA (``register_script`` sends the
    script's text only if Redis does not know it). Raises what redis raises
    when Redis cannot be reached.
    """
    keys, args = _publish_call(comparison_id, slots, slot_ttl_s)
    return bool(await client.register_script(_PUBLISH)(keys=keys, args=args))


def publish_comparison_sync(
    client: redis.Redis, comparison_id: uuid.UUID | str, *, slots: int, slot_ttl_s: float
) -> bool:
    """``publish_comparison_now`` without an event loop (tests, tools)."""
    keys, args = _publish_call(comparison_id, slots, slot_ttl_s)
    return bool(client.register_script(_PUBLISH)(keys=keys, args=args))


def _publish_call(
    comparison_id: uuid.UUID | str, slots: int, slot_ttl_s: float
) -> tuple[list[str], list[str | bytes | int]]:
    """The publish script's keys and arguments, with a fresh token for the drain it may start."""
    token = new_token()
    args: list[str | bytes | int] = [
        str(comparison_id),
        token,
        drain_message(token),
        slots,
        round(slot_ttl_s * 1000),
    ]
    return [PENDING_KEY, SLOTS_KEY, INTERACTIVE_QUEUE], args


class DrainSlot:
    """The worker's side: one drain's token, and what it does with the queue."""

    def __init__(self, client: redis.Redis, token: str, *, slot_ttl_s: float) -> None:
        self._client = client
        self._next = client.register_script(_NEXT)
        self._hand_on = client.register_script(_HAND_ON)
        self.token = token
        self._ttl_ms = round(slot_ttl_s * 1000)

    def next(self, finished: str | None = None) -> str | None:
        """Announce ``finished`` (the id just run, its status committed), then pop:
        the oldest pending id, the slot kept; or None, and the slot released."""
        found = self._next(
            keys=[PENDING_KEY, SLOTS_KEY], args=[self.token, self._ttl_ms, finished or ""]
        )
        if found is None:
            return None
        return found.decode() if isinstance(found, bytes) else str(found)

    def hand_on(self, finished: str | None = None) -> str:
        """Announce ``finished``, keep the slot and publish this drain's continuation;
        the queue it went to."""
        queue = self._hand_on(
            keys=[SLOTS_KEY, INTERACTIVE_QUEUE, BATCH_QUEUE],
            args=[self.token, drain_message(self.token), self._ttl_ms, finished or ""],
        )
        return queue.decode() if isinstance(queue, bytes) else str(queue)

    def announce(self, finished: str) -> None:
        """Announce ``finished`` alone (a drain stopping between its script calls).

        Logged, not raised: it runs on the way out of an exception, which it
        must not hide, and it is only a wake-up call.
        """
        try:
            announce_finished(self._client, finished)
        except Exception as exc:
            log.warning("could not announce a finished comparison: %s", type(exc).__name__)


def drain(
    slot: DrainSlot,
    run: Callable[[uuid.UUID], object],
    *,
    max_comparisons: int,
    max_s: float,
) -> str:
    """A drain task's body: ``run`` each pending id until none is left or the share is
    run (``max_comparisons``, or ``max_s`` since it began), then hand on; its outcome.

    ``run`` is the per-id task's body without its announcement, which the
    script call after it makes (see the module's docstring); it records a
    comparison's own failure before raising. A soft time limit (``SoftTimeLimitExceeded``, from the
    comparison that overran) ends the drain after a hand-on, so the rest run in
    a fresh task with fresh limits; any other exception is logged and the next
    id runs, as the next per-id message would.
    """
    began = time.monotonic()
    ran = 0
    outcome = "drained"
    # The id run last and not announced yet: the next script call announces it.
    finished: str | None = None
    try:
        while True:
            if ran >= max_comparisons or time.monotonic() - began >= max_s:
                outcome = f"handed on to {slot.hand_on(finished)}"
                finished = None
                break
            pending = slot.next(finished)
            finished = None
            if pending is None:
                break
            ran += 1
            try:
                comparison_id = uuid.UUID(pending)
            except ValueError:
                log.error("a pending id that is not a comparison id", extra={"pending": pending})
                continue
            # Announced whatever the run's outcome, as the per-id task does.
            finished = str(comparison_id)
            try:
                run(comparison_id)
            except SoftTimeLimitExceeded:
                # This comparison is failed already; the hard limit is seconds away.
                outcome = f"time limit; handed on to {slot.hand_on(finished)}"
                finished = None
                break
            except Exception:
                # The comparison recorded its own failure, or (the database down)
                # stays queued or running for the sweeper. The next one may well run.
                log.exception("a comparison raised in a drain", extra={"comparison_id": pending})
    finally:
        # Only on an exception out of a script call or the loop: every way out
        # above announced in its own call.
        if finished is not None:
            slot.announce(finished)
    log.info("drain ended", extra={"ran": ran, "outcome": outcome})
    return outcome


__all__ = [
    "DRAIN_TASK",
    "PENDING_KEY",
    "SLOTS_KEY",
    "DrainSlot",
    "drain",
    "drain_message",
    "new_token",
    "publish_comparison_now",
    "publish_comparison_sync",
]
