"""A real PostgreSQL, migrated once per run; every test rolls back what it wrote.

Each test's work runs inside one outer transaction on one connection; the
code under test commits to savepoints of it (``join_transaction_mode=
"create_savepoint"``), and the test's end rolls everything back.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import Connection, Engine
from sqlalchemy.orm import Session, sessionmaker

from services.db.migrate import upgrade
from services.db.session import make_engine
from services.stack.servers import PostgresHandle, start_postgres
from services.storage import LocalBlobStore
from tests.reading import sandbox  # noqa: F401  (a fixture)


@pytest.fixture(scope="session")
def postgres(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PostgresHandle]:
    handle = start_postgres(tmp_path_factory.mktemp("pg"))
    yield handle
    handle.stop()


@pytest.fixture(scope="session")
def engine(postgres: PostgresHandle) -> Iterator[Engine]:
    upgrade(postgres.url)
    engine = make_engine(postgres.url)
    yield engine
    engine.dispose()


@pytest.fixture
def connection(engine: Engine) -> Iterator[Connection]:
    with engine.connect() as connection:
        outer = connection.begin()
        yield connection
        outer.rollback()


@pytest.fixture
def session_factory(connection: Connection) -> sessionmaker[Session]:
    return sessionmaker(
        bind=connection, join_transaction_mode="create_savepoint", expire_on_commit=False
    )


@pytest.fixture
def session(session_factory: sessionmaker[Session]) -> Iterator[Session]:
    with session_factory() as session:
        yield session


@pytest.fixture
def blobs(tmp_path: Path) -> LocalBlobStore:
    return LocalBlobStore(tmp_path / "blobs")


@pytest.fixture
def uploads_dir(tmp_path: Path) -> Path:
    return tmp_path / "uploads"
