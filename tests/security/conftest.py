"""A real, migrated PostgreSQL per run; each test rolls back (the fixtures of tests/db)."""

from tests.db.conftest import (  # noqa: F401  (fixtures)
    blobs,
    connection,
    engine,
    postgres,
    session,
    session_factory,
)
