"""Engines and sessions for PostgreSQL through psycopg 3."""

from __future__ import annotations

import os
import select
from collections.abc import Callable
from typing import Any

import orjson
from psycopg.types.json import set_json_dumps, set_json_loads
from sqlalchemy import Connection, Engine, create_engine, event, make_url
from sqlalchemy.exc import DisconnectionError
from sqlalchemy.orm import Session, sessionmaker

from services.settings import to_sqlalchemy_url


def _dumps(value: Any) -> bytes:
    # Non-str keys as the json module writes them (str(key)); NaN never
    # reaches here (undefined values are None by then).
    return orjson.dumps(value, option=orjson.OPT_NON_STR_KEYS)


# JSON and JSONB parameters and columns, for every connection of the process:
# orjson is several times faster than the json module both ways, and the
# result of a comparison (tens of KB) is encoded once per run.
set_json_dumps(_dumps)
set_json_loads(orjson.loads)


def make_engine(url: str, *, asynchronous_commit: bool = False, **options: Any) -> Engine:
    """An engine for ``url`` (``postgresql://`` or ``postgresql+psycopg://``).

    ``options`` go to ``create_engine`` as they are.

    ``asynchronous_commit``: its connections run with ``synchronous_commit =
    off`` (set when they connect: no statement of their own), so a COMMIT
    returns before its WAL reaches the disk. Only for writes that are safe to
    lose in a crash of PostgreSQL itself (the last fraction of a second of
    them, never a corrupt database): a comparison run's, which the sweeper
    runs again to the same result (``services.comparison_runs``).

    A connection dropped by a database restart is replaced on checkout instead
    of failing the request or task that drew it. Not by SQLAlchemy's
    ``pool_pre_ping`` (a ``SELECT 1`` round trip before every checkout, which
    cost more than the queries of a poll), but by looking at the socket: an
    idle connection has nothing to read unless the server closed it (EOF) or
    said it is shutting down, so a readable socket means a dead connection.
    """
    url = to_sqlalchemy_url(url)
    if asynchronous_commit:
        options = _with_server_option(url, "synchronous_commit=off", options)
    engine = create_engine(url, **options)
    if not options.get("pool_pre_ping"):
        event.listen(engine, "checkout", _refuse_dead_connection)
    return engine


def _with_server_option(url: str, setting: str, options: dict[str, Any]) -> dict[str, Any]:
    """``options`` whose connect_args add ``-c setting`` to libpq's ``options``.

    Added to what the connection would have had otherwise (connect_args', the
    URL's ``?options=``, or PGOPTIONS, in libpq's order): a value given here
    replaces theirs.
    """
    connect_args = dict(options.get("connect_args") or {})
    given = connect_args.get("options")
    if given is None:
        in_url = make_url(url).query.get("options")
        given = " ".join(in_url) if isinstance(in_url, tuple) else in_url
    if given is None:
        given = os.environ.get("PGOPTIONS")
    connect_args["options"] = f"{given} -c {setting}" if given else f"-c {setting}"
    return options | {"connect_args": connect_args}


def _refuse_dead_connection(dbapi_connection: Any, record: Any, proxy: Any) -> None:
    """Raise ``DisconnectionError`` (the pool then opens a new one) if the server hung up."""
    pgconn = dbapi_connection.pgconn
    if dbapi_connection.closed or pgconn.status != 0:  # 0: CONNECTION_OK
        raise DisconnectionError("the connection is closed")
    readable, _, _ = select.select([pgconn.socket], [], [], 0)
    if readable:
        raise DisconnectionError("the server closed the connection, or is closing it")


def make_session_factory(engine: Engine, *, autocommit: bool = False) -> sessionmaker[Session]:
    """Sessions on ``engine``; with ``autocommit`` each statement commits on its own.

    Autocommit is for boundaries whose work is one statement (a poll's read,
    a claim): no BEGIN and COMMIT round trips around it. Anything that must
    be atomic across statements takes a session without it.
    """
    # expire_on_commit=False: rows stay readable after the boundary commits
    # (the API serialises them after the commit, the task logs them).
    bind = engine.execution_options(isolation_level="AUTOCOMMIT") if autocommit else engine
    return sessionmaker(bind, expire_on_commit=False)


def make_autocommit_connections(engine: Engine) -> Callable[[], Connection]:
    """Connections on ``engine`` in autocommit, for steps of one statement.

    Lighter than ``make_session_factory(engine, autocommit=True)``'s sessions:
    for a statement sent through the driver a session is only overhead (in
    the worker, a session cost twice the CPU of a connection around one claim).
    """
    return engine.execution_options(isolation_level="AUTOCOMMIT").connect
