"""Shared fixtures: where the real C3D corpus lives.

Tests read real files from ``../shared/c3d`` (override with ``C3DSIM_CORPUS``);
they are never copied into the repository.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import Connection, Engine
from sqlalchemy.orm import Session, sessionmaker

from devstack.servers import PostgresHandle, start_postgres
from services.db.migrate import upgrade
from services.db.session import make_engine

REPO = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("C3DSIM_CORPUS", REPO.parent / "shared" / "c3d")).resolve()
_REPORT = pytest.StashKey[list[str]]()


def pytest_configure(config: pytest.Config) -> None:
    # Fail the run, not skip: a suite that silently skips its real-file tests
    # would pass while proving nothing.
    if not (CORPUS / "INDEX.tsv").is_file():
        raise pytest.UsageError(f"the C3D corpus is missing: {CORPUS} (set C3DSIM_CORPUS)")
    config.stash[_REPORT] = []


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    for line in config.stash.get(_REPORT, []):
        terminalreporter.write_line(line)


@pytest.fixture(scope="session")
def report(pytestconfig: pytest.Config) -> Callable[[str], None]:
    """Add a line to the end of the run's output (a sweep's counts, say)."""
    return pytestconfig.stash[_REPORT].append


@pytest.fixture(scope="session")
def corpus() -> Path:
    return CORPUS


@pytest.fixture(scope="session")
def postgres(tmp_path_factory: pytest.TempPathFactory) -> Iterator[PostgresHandle]:
    """One real PostgreSQL for the run's database tests (the e2e stacks start their own)."""
    handle = start_postgres(tmp_path_factory.mktemp("pg"))
    yield handle
    handle.stop()


@pytest.fixture(scope="session")
def engine(postgres: PostgresHandle) -> Iterator[Engine]:
    """An engine on it, migrated to head."""
    upgrade(postgres.url)
    engine = make_engine(postgres.url)
    yield engine
    engine.dispose()


# Each test's work runs inside one outer transaction on one connection; the
# code under test commits to savepoints of it (join_transaction_mode=
# "create_savepoint"), and the test's end rolls everything back.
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
