"""Waking requests that wait for a comparison to finish (``Prefer: wait=N``).

The worker publishes a comparison's id on a Redis channel once its final
status is committed. One listener task per API process subscribes to that
channel and sets the events of the requests waiting for that id. The message
is only a hint to look again: a waiting request re-reads the row, and it also
does so every ``RECHECK_S`` in case a message was lost (Redis restarted, the
listener reconnecting), so a lost message costs at most that much delay.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections import defaultdict
from collections.abc import AsyncIterator
from typing import Final

import redis.asyncio

from broker.queue import FINISHED_CHANNEL

log = logging.getLogger("c3dsim.api.completions")

RECHECK_S: Final = 1.0
_RECONNECT_S: Final = 1.0


class Completions:
    def __init__(self, redis_url: str) -> None:
        self._redis_url = redis_url
        self._waiters: defaultdict[str, set[asyncio.Event]] = defaultdict(set)
        self._task: asyncio.Task[None] | None = None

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

    def _announce(self, comparison_id: str) -> None:
        for event in self._waiters.get(comparison_id, ()):
            event.set()

    async def _listen(self) -> None:
        while True:
            client = redis.asyncio.Redis.from_url(self._redis_url, socket_connect_timeout=1.0)
            try:
                async with client.pubsub(ignore_subscribe_messages=True) as pubsub:
                    await pubsub.subscribe(FINISHED_CHANNEL)
                    while True:
                        message = await pubsub.get_message(timeout=RECHECK_S)
                        if message is not None and message.get("type") == "message":
                            data = message["data"]
                            self._announce(data.decode() if isinstance(data, bytes) else str(data))
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                # Waiting requests fall back to re-reading the row meanwhile.
                log.warning("comparison notifications interrupted: %s", type(exc).__name__)
                await asyncio.sleep(_RECONNECT_S)
            finally:
                await client.aclose()
