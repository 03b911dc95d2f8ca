"""Shared fixtures: where the real C3D corpus lives.

Tests read real files from ``../shared/c3d`` (override with ``C3DSIM_CORPUS``);
they are never copied into the repository.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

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
