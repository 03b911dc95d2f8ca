"""The ``c3dsim`` command: compare, inspect and synthesise C3D recordings; use a service.

One module per command; each adds its parser and a ``run(args) -> int``.
Failures the user can act on are ``CommandError``s and end as one line on
stderr; exit codes are 0 (done), 1 (bad input) and 2 (bad usage).

A command's module is imported only when that command is asked for: importing
them all costs about a second (``keys`` alone loads SQLAlchemy), which
``c3dsim --help`` or a one-off ``compare`` should not pay.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable, Sequence
from typing import Final, Protocol

from cli.common import CommandError

PROG = "c3dsim"


class _CommandModule(Protocol):
    def add_parser(self, commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None: ...


# Every command in the order --help lists it, the module that defines it, and
# the line --help shows for it. The line is the module's own ``help=``, repeated
# here so that listing the commands imports none of them; tests/test_cli.py
# checks that the two agree.
COMMANDS: Final = (
    ("compare", "cli.compare", "compare two recordings (Pearson r, MSE, RMSE)"),
    ("inspect", "cli.inspect", "show what a C3D file holds"),
    ("synth", "cli.synth", "write a synthetic rowing-ergometer recording"),
    ("keys", "cli.keys", "create, revoke and list API keys"),
    ("ingest", "cli.ingest", "upload every C3D file of a folder not stored yet"),
    ("submit", "cli.remote", "ask the service to compare two stored recordings"),
    ("wait", "cli.remote", "wait for a comparison to finish"),
    ("results", "cli.remote", "show a comparison's result"),
)
_DESCRIPTION = "How similar are two recorded 3D movements? C3D in, indicators out."


def _command_of(argv: Sequence[str]) -> str | None:
    # The top level has no option that takes a value, so the first argument that
    # is not an option names the command (as argparse itself will read it).
    return next((arg for arg in argv if not arg.startswith("-")), None)


def _parser(full: str | Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser, with the real sub-parsers of the modules in ``full`` (all when None).

    Every other command gets a placeholder with its --help line that accepts
    anything: enough to list it, and ``main`` builds the real one if it is chosen.
    """
    parser = argparse.ArgumentParser(prog=PROG, description=_DESCRIPTION)
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = {module for _, module, _ in COMMANDS} if full is None else set(full)
    added: set[str] = set()
    for name, module, help_line in COMMANDS:
        if module in wanted:
            if module not in added:
                command: _CommandModule = importlib.import_module(module)
                command.add_parser(commands)
                added.add(module)
        else:
            placeholder = commands.add_parser(name, help=help_line, add_help=False)
            placeholder.add_argument("rest", nargs=argparse.REMAINDER)
    return parser


def main(argv: list[str] | None = None) -> int:
    arguments = sys.argv[1:] if argv is None else argv
    chosen = _command_of(arguments)
    modules = [module for name, module, _ in COMMANDS if name == chosen]
    try:
        args = _parser(modules).parse_args(arguments)
        if not hasattr(args, "run"):
            # A placeholder was chosen after all (an argument read differently
            # from _command_of's guess): parse again with every real parser.
            args = _parser().parse_args(arguments)
    except SystemExit as exit_:
        # argparse exits on --help (0) and on usage errors (2, message printed).
        return exit_.code if isinstance(exit_.code, int) else 2
    run: Callable[[argparse.Namespace], int] = args.run
    try:
        return run(args)
    except CommandError as exc:
        print(f"{PROG}: error: {exc.message}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # The reader of our output went away (``| head``): stop quietly, and
        # keep Python from complaining again while flushing stdout at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
