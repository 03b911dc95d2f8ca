"""The import-linter contracts of ``make lint`` hold, and break when the layering is broken.

The broken cases run lint-imports on a copy of the tree with one import added, so the
contract is shown to catch exactly what it promises to.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("services", "api", "worker", "broker", "cli", "client", "devstack")
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint(tree: Path) -> subprocess.CompletedProcess[str]:
    # grimp reads the packages from sys.path: the copy must come first, not the
    # editable install of the real tree.
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(tree / "pyproject.toml"), "--no-cache"],
        cwd=tree,
        env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    for package in PACKAGES:
        shutil.copytree(
            ROOT / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    return tmp_path


def test_the_tree_as_it_is_keeps_every_contract(tree: Path) -> None:
    run = _lint(tree)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "0 broken" in run.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("services/options.py", "import fastapi", "The domain imports no adapter"),
        ("services/recordings.py", "import celery", "The domain imports no adapter"),
        ("services/erasure.py", "import api.problems", "The domain imports no adapter"),
        ("api/health.py", "import worker.app", "api and worker never import each other"),
    ],
)
def test_an_import_across_the_layers_breaks_the_lint(
    tree: Path, module: str, line: str, contract: str
) -> None:
    path = tree / module
    path.write_text(path.read_text() + f"\n{line}  # added by the test\n")
    run = _lint(tree)
    assert run.returncode != 0
    broken = [row for row in run.stdout.splitlines() if row.endswith("BROKEN")]
    assert any(row.startswith(contract) for row in broken), run.stdout
