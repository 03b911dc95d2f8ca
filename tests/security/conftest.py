"""The database tests' blob store fixture; the database itself is in tests/conftest.py."""

from tests.db.conftest import blobs  # noqa: F401  (a fixture)
