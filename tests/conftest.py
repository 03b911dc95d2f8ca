"""Shared fixtures: where the real C3D corpus lives.

Tests read real files from ``../shared/c3d`` (override with ``C3DSIM_CORPUS``);
they are never copied into the repository.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("C3DSIM_CORPUS", REPO.parent / "shared" / "c3d")).resolve()


def pytest_configure(config: pytest.Config) -> None:
    # Fail the run, not skip: a suite that silently skips its real-file tests
    # would pass while proving nothing.
    if not (CORPUS / "INDEX.tsv").is_file():
        raise pytest.UsageError(f"the C3D corpus is missing: {CORPUS} (set C3DSIM_CORPUS)")


@pytest.fixture(scope="session")
def corpus() -> Path:
    return CORPUS
