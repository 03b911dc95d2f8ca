"""Waking requests that wait for a comparison to finish (``Prefer: wait=N``).

The worker publishes a comparison's id on a Redis channel once its final
status is committed. One listener task per API process subscribes to that
channel and sets the events of the requests waiting for that id. The message
is only a hint to look again: a waiting request re-reads the row, and it also
does so every ``RECHECK_S`` in case a message was lost (Redis restarted, the
listener reconnecting), so a lost message costs at most that much delay.

A comparison this process has just queued (``created``) and heard nothing of
since cannot have finished, as long as the subscription has held since: the
request waiting for it need not read the row before the announcement, only
after it (``unfinished``). That is the common case (a client POSTs, then
GETs with ``Prefer: wait``), and it halves the reads a wait costs. A
finished status that is never announced (a comparison failed because its
recording was deleted meanwhile, a lost message) is then seen at the next
recheck, within ``RECHECK_S``, as it is by any request already waiting.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import uuid
from collections import defaultdict
from collections.abc import AsyncIterator
from typing import Final

import redis.asyncio

from broker.queue import FINISHED_CHANNEL

log = logging.getLogger("c3dsim.api.completions")

RECHECK_S: Final = 1.0
_RECONNECT_S: Final = 1.0
# Bounds on what the process remembers (a dict entry each): comparisons
# created here and not heard finished yet (their announcement may never come),
# and the ids heard finished lately (an announcement may overtake the
# ``created`` of its comparison: see there).
_UNFINISHED_MAX: Final = 10_000
_HEARD_MAX: Final = 4_096


class Completions:
    def __init__(self, redis_url: str) -> None:
        self._redis_url = redis_url
        self._waiters: defaultdict[str, set[asyncio.Event]] = defaultdict(set)
        self._task: asyncio.Task[None] | None = None
        # Counts the listener's confirmed subscriptions; the current one holds
        # while ``_subscribed``. An expectation made under an earlier one is void.
        self._subscription = 0
        self._subscribed = False
        self._unfinished: dict[str, tuple[int, uuid.UUID]] = {}
        self._heard: dict[str, None] = {}

    def start(self) -> None:
        self._task = asyncio.create_task(self._listen(), name="comparison-completions")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task

    @contextlib.asynccontextmanager
    async def watch(self, comparison_id: str) -> AsyncIterator[asyncio.Event]:
        """An event set when the comparison is announced finished (register, then re-read)."""
        event = asyncio.Event()
        self._waiters[comparison_id].add(event)
        try:
            yield event
        finally:
            waiting = self._waiters.get(comparison_id)
            if waiting is not None:
                waiting.discard(event)
                if not waiting:
                    del self._waiters[comparison_id]

    def created(self, comparison_id: str, tenant_id: uuid.UUID) -> None:
        """Note a comparison of ``tenant_id`` this process has just committed as queued."""
        # Heard already: a worker was quicker than the request that made it.
        if not self._subscribed or comparison_id in self._heard:
            return
        if len(self._unfinished) >= _UNFINISHED_MAX:
            self._unfinished.pop(next(iter(self._unfinished)))
        self._unfinished[comparison_id] = (self._subscription, tenant_id)

    def unfinished(self, comparison_id: str, tenant_id: uuid.UUID) -> bool:
        """Whether the comparison is surely not finished yet, without reading it.

        True only for a comparison of ``tenant_id`` created here under the
        subscription that still holds, and not announced since: any other
        (another tenant's, another process', an old one) is read as before.
        """
        expected = self._unfinished.get(comparison_id)
        return self._subscribed and expected == (self._subscription, tenant_id)

    def _announce(self, comparison_id: str) -> None:
        self._unfinished.pop(comparison_id, None)
        if len(self._heard) >= _HEARD_MAX:
            self._heard.pop(next(iter(self._heard)))
        self._heard[comparison_id] = None
        for event in self._waiters.get(comparison_id, ()):
            event.set()

    async def _listen(self) -> None:
        while True:
            client = redis.asyncio.Redis.from_url(self._redis_url, socket_connect_timeout=1.0)
            try:
                async with client.pubsub() as pubsub:
                    await pubsub.subscribe(FINISHED_CHANNEL)
                    while True:
                        message = await pubsub.get_message(timeout=RECHECK_S)
                        if message is None:
                            continue
                        if message.get("type") == "message":
                            data = message["data"]
                            self._announce(data.decode() if isinstance(data, bytes) else str(data))
                        elif message.get("type") == "subscribe":
                            # Confirmed: every announcement published from now on reaches us.
                            self._subscription += 1
                            self._subscribed = True
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                # Waiting requests fall back to re-reading the row meanwhile.
                log.warning("comparison notifications interrupted: %s", type(exc).__name__)
                self._subscribed = False
                await asyncio.sleep(_RECONNECT_S)
            finally:
                self._subscribed = False
                await client.aclose()
