"""Fixtures of the database tests (the database and the rolled-back session: tests/conftest.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.storage import LocalBlobStore
from tests.reading import sandbox  # noqa: F401  (a fixture)


@pytest.fixture
def blobs(tmp_path: Path) -> LocalBlobStore:
    return LocalBlobStore(tmp_path / "blobs")


@pytest.fixture
def uploads_dir(tmp_path: Path) -> Path:
    return tmp_path / "uploads"
