"""The ``c3dsim`` command: compare, inspect and synthesise C3D recordings; use a service.

One module per command; each adds its parser and a ``run(args) -> int``.
Failures the user can act on are ``CommandError``s and end as one line on
stderr; exit codes are 0 (done), 1 (bad input) and 2 (bad usage).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from cli import compare, ingest, inspect, keys, remote, synth
from cli.common import CommandError

PROG = "c3dsim"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description="How similar are two recorded 3D movements? C3D in, indicators out."
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in (compare, inspect, synth, keys, ingest, remote):
        command.add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    try:
        args = parser.parse_args(argv)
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
