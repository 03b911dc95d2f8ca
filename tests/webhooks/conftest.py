"""The webhook tests commit for real, on the run's PostgreSQL (tests/conftest.py).

Their tables are truncated after each test.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sqlalchemy import Engine, text
from sqlalchemy.orm import Session, sessionmaker

from services.db.session import make_session_factory


@pytest.fixture
def session_factory(engine: Engine) -> Iterator[sessionmaker[Session]]:
    # Real commits: deliver_due claims with FOR UPDATE SKIP LOCKED and commits
    # its lease before sending, as it does in the worker.
    yield make_session_factory(engine)
    with engine.begin() as connection:
        connection.execute(
            text("TRUNCATE webhook_attempts, webhook_deliveries, webhook_endpoints CASCADE")
        )
