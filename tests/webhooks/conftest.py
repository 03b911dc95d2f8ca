"""A real, migrated PostgreSQL for the webhook tests; committed work is truncated after each."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session, sessionmaker

from services.db.migrate import upgrade
from services.db.session import make_engine, make_session_factory
from services.stack.servers import PostgresHandle, start_postgres


@pytest.fixture(scope="session")
def webhook_postgres(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PostgresHandle]:
    handle = start_postgres(tmp_path_factory.mktemp("pg-webhooks"))
    yield handle
    handle.stop()


@pytest.fixture(scope="session")
def webhook_engine(webhook_postgres: PostgresHandle) -> Iterator[Engine]:
    upgrade(webhook_postgres.url)
    engine = make_engine(webhook_postgres.url)
    yield engine
    engine.dispose()


@pytest.fixture
def session_factory(webhook_engine: Engine) -> Iterator[sessionmaker[Session]]:
    # Real commits: deliver_due claims with FOR UPDATE SKIP LOCKED and commits
    # its lease before sending, as it does in the worker.
    yield make_session_factory(webhook_engine)
    with webhook_engine.begin() as connection:
        connection.execute(
            text("TRUNCATE webhook_attempts, webhook_deliveries, webhook_endpoints CASCADE")
        )
