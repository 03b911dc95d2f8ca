"""Engines and sessions for PostgreSQL through psycopg 3."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine, create_engine
from sqlalchemy.orm import Session, sessionmaker

from services.settings import to_sqlalchemy_url


def make_engine(url: str, **options: Any) -> Engine:
    """An engine for ``url`` (``postgresql://`` or ``postgresql+psycopg://``).

    ``options`` go to ``create_engine`` as they are.

    ``pool_pre_ping``: a connection dropped by a database restart is replaced
    on checkout instead of failing the request or task that drew it.
    """
    options.setdefault("pool_pre_ping", True)
    return create_engine(to_sqlalchemy_url(url), **options)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    # expire_on_commit=False: rows stay readable after the boundary commits
    # (the API serialises them after the commit, the task logs them).
    return sessionmaker(engine, expire_on_commit=False)
