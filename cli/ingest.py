"""``c3dsim ingest DIR``: store a folder of C3D files on the service, each once.

See ``client.ingest`` for what happens to each file. Here: the
arguments, the progress (a bar on a terminal, a line per file otherwise, both
on stderr) and the summary (stdout; ``--json`` for scripts). Exit codes: 0 when
every file was uploaded, skipped or rejected (a rejection is the service's
answer about a file, reported with its reason); 1 when any failed (run again
to retry them); 130 when interrupted (run again to carry on).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Final

from cli.common import BadInput, UsageError, print_json
from cli.remote import add_connection_arguments, connect, service_errors

if TYPE_CHECKING:
    from client.ingest import FileOutcome, IngestSummary

DEFAULT_JOBS: Final = 4
_MAX_JOBS: Final = 64


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = commands.add_parser(
        "ingest",
        help="upload every C3D file of a folder not stored yet",
        description="Walk DIR for *.c3d files (any case), ask the service by SHA-256 whether "
        "each is stored, and upload those that are not, in parallel, with metadata taken from "
        "their path. Run it again after an interruption: it skips what was stored.",
        epilog="Pattern placeholders: {subject}, {session}, {trial} (the recording's fields), "
        "{tag} (adds a tag), {_} or * (any name, not stored), **/ (any folders). The pattern "
        "matches the path relative to DIR, literal text in any case. Files it does not match "
        "are uploaded without path metadata and listed in the summary.",
    )
    parser.add_argument("root", type=Path, metavar="DIR")
    parser.add_argument(
        "--pattern",
        help="where the metadata sits in the path, e.g. '{subject}/{session}/{trial}.c3d'",
    )
    parser.add_argument(
        "--jobs",
        type=int,
        default=DEFAULT_JOBS,
        help=f"uploads at once (default: {DEFAULT_JOBS})",
    )
    parser.add_argument(
        "--tag",
        action="append",
        default=[],
        dest="tags",
        help="a tag for every uploaded recording (repeat for more)",
    )
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--quiet", action="store_true", help="no progress on stderr (the summary still prints)"
    )
    add_connection_arguments(parser)
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from client.ingest import ingest
    from client.pattern import PathPattern, PatternError

    # Everything that can be refused is refused before the first request.
    if not args.root.is_dir():
        raise BadInput(f"{args.root}: not a folder")
    if not 1 <= args.jobs <= _MAX_JOBS:
        raise UsageError(f"--jobs must be between 1 and {_MAX_JOBS}")
    try:
        pattern = PathPattern.parse(args.pattern) if args.pattern is not None else None
    except PatternError as exc:
        raise UsageError(f"--pattern {args.pattern!r}: {exc}") from None
    tags = [tag.strip() for tag in args.tags if tag.strip()]
    root = args.root.resolve()

    with connect(args) as client, service_errors(), _progress(args.quiet) as (found, done):
        summary = ingest(
            client,
            root,
            pattern=pattern,
            tags=tags,
            jobs=args.jobs,
            on_found=found,
            on_outcome=done,
        )
    if args.json:
        print_json(summary.to_dict())
    else:
        print("\n".join(render(summary)))
    if summary.interrupted:
        print("c3dsim: interrupted; run the same command again to carry on", file=sys.stderr)
        return 130
    return 0 if summary.ok else 1


Progress = tuple[Callable[[int], None], Callable[["FileOutcome"], None]]


@contextmanager
def _progress(quiet: bool) -> Iterator[Progress]:
    """Callbacks showing the ingest as it goes: a rich bar on a terminal, plain lines if not."""
    if quiet:
        yield (lambda _: None), (lambda _: None)
    elif sys.stderr.isatty():
        with _bar() as callbacks:
            yield callbacks
    else:

        def line(outcome: FileOutcome) -> None:
            print(_describe(outcome), file=sys.stderr, flush=True)

        yield (lambda _: None), line


@contextmanager
def _bar() -> Iterator[Progress]:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        SpinnerColumn,
        TextColumn,
        TimeElapsedColumn,
    )

    counts = dict.fromkeys(("uploaded", "skipped", "rejected", "failed"), 0)
    with Progress(
        SpinnerColumn(),
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[counts]}"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=False,
    ) as progress:
        task = progress.add_task("listing", total=None, counts="")

        def found(total: int) -> None:
            progress.update(task, total=total, description="ingest")

        def done(outcome: FileOutcome) -> None:
            counts[outcome.outcome] += 1
            shown = ", ".join(f"{n} {name}" for name, n in counts.items() if n)
            if outcome.outcome in ("rejected", "failed"):
                # Above the bar, so that problems are seen as they happen.
                progress.console.print(_describe(outcome), markup=False, highlight=False)
            progress.update(task, advance=1, counts=shown)

        yield found, done


def _describe(outcome: FileOutcome) -> str:
    text = f"{outcome.outcome:<8} {outcome.path}"
    if outcome.outcome in ("rejected", "failed") and outcome.reason:
        code = f"{outcome.code}: " if outcome.code else ""
        text += f": {code}{outcome.reason}"
    elif outcome.duplicate_of:
        text += f" (same bytes as {outcome.duplicate_of})"
    return text


def render(summary: IngestSummary) -> list[str]:
    """The summary for a person: the counts, then every file that needs a look."""
    counts = summary.counts
    lines = [f"ingest of {summary.root}: {summary.files_found} files in {summary.elapsed_s:.1f} s"]
    for name, note in (
        ("uploaded", ""),
        ("skipped", " (already stored)"),
        ("rejected", " (the service refused them; see below)"),
        ("failed", " (run again to retry them)"),
        ("not_done", " (interrupted; run again)"),
    ):
        if name != "not_done" or counts[name]:
            lines.append(f"  {name:<9} {counts[name]:>6}{note if counts[name] else ''}")
    for name, entries in (("rejected", summary.of("rejected")), ("failed", summary.of("failed"))):
        if entries:
            lines += ["", f"{name} ({len(entries)})"]
            lines += [f"  {_describe(o)[9:]}" for o in entries]
    if summary.unmatched_pattern:
        lines += [
            "",
            f"not matching the pattern, uploaded without path metadata "
            f"({len(summary.unmatched_pattern)})",
            *(f"  {path}" for path in summary.unmatched_pattern),
        ]
    return lines
