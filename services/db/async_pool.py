"""A few asyncio psycopg connections, for the reads an event loop serves itself.

A poll of a comparison is one query. Sent through SQLAlchemy in a worker
thread it cost several times the query: the thread hand-off and the ORM's
statement machinery. Here the query goes out from the event loop on a
connection of its own, in autocommit (no BEGIN, no ROLLBACK), as a prepared
statement. Writes and anything transactional stay with SQLAlchemy sessions.

A connection is checked before use as the engines' are (``services.db.session``):
a readable socket on an idle connection means the server hung up; it is
replaced. One left mid-transaction or broken by a failed query is dropped.
psycopg's own errors come out (``psycopg.OperationalError`` when the server
is down): the API maps them to 503 as it does SQLAlchemy's.
"""

from __future__ import annotations

import asyncio
import contextlib
import select
from collections.abc import AsyncIterator
from typing import Any, Final

import psycopg

from services.db import session as _session  # noqa: F401  (orjson for JSON columns)

_OK: Final = 0  # libpq's CONNECTION_OK


def to_conninfo(url: str) -> str:
    """A libpq URL for ``url`` (SQLAlchemy's ``postgresql+psycopg://`` spelling accepted)."""
    for prefix in ("postgresql+psycopg://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql://" + url[len(prefix) :]
    return url


class AsyncReadPool:
    """At most ``size`` autocommit connections, opened on first use, shared by the loop's tasks."""

    def __init__(self, url: str, *, size: int, connect_timeout_s: int) -> None:
        self._conninfo = to_conninfo(url)
        self._connect_timeout_s = connect_timeout_s
        self._idle: list[psycopg.AsyncConnection[Any]] = []
        self._slots = asyncio.Semaphore(size)
        self._closed = False
        self._closing: set[asyncio.Future[None]] = set()

    @contextlib.asynccontextmanager
    async def connection(self) -> AsyncIterator[psycopg.AsyncConnection[Any]]:
        async with self._slots:
            connection = await self._take()
            try:
                yield connection
            except Exception:
                self._give_back(connection)
                raise
            except BaseException:
                # Cancelled mid-query (the client went away): the state is unknown.
                await connection.close()
                raise
            self._give_back(connection)

    def _give_back(self, connection: psycopg.AsyncConnection[Any]) -> None:
        # Kept only if idle: a failed query may have left it anywhere. Whether the
        # server hung up meanwhile is checked when it is taken again (one select()
        # per use, not two: the check is a system call).
        idle = connection.pgconn.transaction_status == psycopg.pq.TransactionStatus.IDLE
        if not self._closed and not connection.closed and idle and connection.pgconn.status == _OK:
            self._idle.append(connection)
        else:
            self._closing.add(asyncio.ensure_future(connection.close()))
            self._closing = {task for task in self._closing if not task.done()}

    async def _take(self) -> psycopg.AsyncConnection[Any]:
        while self._idle:
            connection = self._idle.pop()
            if _alive(connection):
                return connection
            await connection.close()
        return await psycopg.AsyncConnection.connect(
            self._conninfo, autocommit=True, connect_timeout=self._connect_timeout_s
        )

    async def close(self) -> None:
        self._closed = True
        idle, self._idle = self._idle, []
        for connection in idle:
            await connection.close()


def _alive(connection: psycopg.AsyncConnection[Any]) -> bool:
    if connection.closed or connection.pgconn.status != _OK:
        return False
    readable, _, _ = select.select([connection.pgconn.socket], [], [], 0)
    return not readable
