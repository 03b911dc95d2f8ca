"""The CLI imports what a command needs when it needs it (issue 10, fast start).

What a command loads is checked in a fresh interpreter by the modules it leaves
in ``sys.modules``; how long that takes is benchmarks/bench_cli.py's business.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

import cli
from tests.conftest import REPO

SAMPLE = "kineticstoolkit/data/c3d_test_suite/Sample01"
# The slow imports: SQLAlchemy (only `keys` needs it), scipy's signal, interpolate
# and fft (filters, gap filling, lag search: options a default comparison does not use).
SLOW = ("sqlalchemy", "scipy.signal", "scipy.interpolate", "scipy.fft", "scipy.stats")
# Also watched (a SLOW submodule counts as itself, any other scipy module as "scipy").
_ALSO_WATCHED = ("numpy", "numba", "scipy")


def _loaded_after(code: str) -> set[str]:
    """The watched modules loaded once ``code`` has run in a new interpreter."""
    script = f"import sys\n{code}\nprint(__import__('json').dumps(sorted(sys.modules)))\n"
    # A main guard: the reader's fork server imports __main__ again.
    program = "if __name__ == '__main__':\n" + "".join(
        f"    {line}\n" for line in script.splitlines()
    )
    done = subprocess.run(
        [sys.executable, "-c", program], cwd=REPO, capture_output=True, text=True, check=True
    )
    modules = json.loads(done.stdout.splitlines()[-1])
    watched = (*SLOW, *_ALSO_WATCHED)
    return {m for m in modules if any(m == w or m.startswith(w + ".") for w in watched)}


def _top_level(m: str) -> str:
    return next(w for w in (*SLOW, *_ALSO_WATCHED) if m == w or m.startswith(w + "."))


def test_help_imports_no_command_and_none_of_the_slow_libraries() -> None:
    loaded = _loaded_after(
        "import contextlib, io, cli\n"
        "with contextlib.redirect_stdout(io.StringIO()): code = cli.main(['--help'])\n"
        "assert code == 0"
    )
    assert loaded == set()


@pytest.fixture(scope="module")
def loaded_by_a_default_comparison(corpus: Path) -> set[str]:
    """The watched top-level modules a default ``c3dsim compare`` of two real files loads."""
    files = [str(corpus / SAMPLE / name) for name in ("Eb015pi.c3d", "Eb015vr.c3d")]
    loaded = _loaded_after(
        "import contextlib, io, cli\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    code = cli.main(['compare', *{files!r}])\n"
        "assert code == 0"
    )
    found = {_top_level(m) for m in loaded}
    assert "numpy" in found  # it did compare
    return found


def test_a_default_comparison_loads_none_of_scipys_slow_modules(
    loaded_by_a_default_comparison: set[str],
) -> None:
    assert loaded_by_a_default_comparison & set(SLOW) == set()


def test_a_default_comparison_runs_without_numba(loaded_by_a_default_comparison: set[str]) -> None:
    # One comparison runs on the kernel's numpy engine (the same bits, see
    # tests/test_kernel_engines.py): numba's import and its kernel's load would
    # be most of the command's time.
    assert "numba" not in loaded_by_a_default_comparison
    # Nor scipy at all: numba's import was what pulled in scipy.linalg (0.3 s).
    assert "scipy" not in loaded_by_a_default_comparison


def _help_lines(parser: argparse.ArgumentParser) -> list[str]:
    # The command list of --help (argparse's own layout, at a fixed width).
    return parser.format_help().splitlines()


def test_the_listing_without_imports_equals_the_one_the_modules_build(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("COLUMNS", "100")
    assert _help_lines(cli._parser([])) == _help_lines(cli._parser())


@pytest.mark.parametrize("name", [name for name, _, _ in cli.COMMANDS])
def test_each_command_gets_its_real_parser_when_named(name: str) -> None:
    # The real sub-parser is built (and its module imported) only for the command asked for.
    parser = cli._parser([module for command, module, _ in cli.COMMANDS if command == name])
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    chosen = commands.choices[name]
    assert any(action.dest == "help" for action in chosen._actions)
    others = [c for c, sub in commands.choices.items() if c != name and sub.add_help]
    modules = {module for command, module, _ in cli.COMMANDS if command == name}
    # Only the commands of the same module (submit, wait, results) come with it.
    assert {m for c, m, _ in cli.COMMANDS if c in others} <= modules


def test_an_unknown_command_is_a_usage_error(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["bogus"]) == 2
    assert "invalid choice: 'bogus'" in capsys.readouterr().err


def test_help_before_and_after_the_command(capsys: pytest.CaptureFixture[str]) -> None:
    # `c3dsim -h compare` is the top-level help, as argparse has always read it.
    assert cli.main(["-h", "compare"]) == 0
    assert "COMMAND" in capsys.readouterr().out
    assert cli.main(["compare", "--help"]) == 0
    assert "REF.c3d" in capsys.readouterr().out
