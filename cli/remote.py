"""``c3dsim submit|wait|results``: comparisons on a c3dsim service, from the shell.

The service's address and key come from ``--url`` / ``--key`` or, better for
the key (a command line is visible to every user of the machine), from
``C3DSIM_URL`` / ``C3DSIM_API_KEY``.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

from cli.common import (
    BadInput,
    CommandError,
    UsageError,
    number,
    options_argument,
    print_json,
)

if TYPE_CHECKING:
    from client import C3DSimClient, Comparison

URL_ENV: Final = "C3DSIM_URL"
KEY_ENV: Final = "C3DSIM_API_KEY"
AXES: Final = ("x", "y", "z")
CSV_COLUMNS: Final = (
    "label",
    "pearson",
    "mse",
    "rmse",
    "frames",
    *(f"{name}_{axis}" for axis in AXES for name in ("pearson", "mse")),
)


def add_connection_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("service")
    group.add_argument("--url", help=f"the service's base URL (default: ${URL_ENV})")
    group.add_argument(
        "--key", help=f"an API key (default: ${KEY_ENV}; unlike --key, not shown by ps)"
    )
    group.add_argument(
        "--timeout", type=float, default=120.0, help="seconds per request (default: 120)"
    )
    group.add_argument(
        "--retries",
        type=int,
        default=4,
        help="how often a request that failed transiently is sent again (default: 4)",
    )


def connect(args: argparse.Namespace) -> C3DSimClient:
    """A client for the service the arguments (or the environment) name."""
    from client import C3DSimClient

    url = args.url or os.environ.get(URL_ENV)
    key = args.key or os.environ.get(KEY_ENV)
    if not url:
        raise UsageError(f"no service URL: give --url or set {URL_ENV}")
    if not key:
        raise UsageError(f"no API key: give --key or set {KEY_ENV}")
    if not url.startswith(("http://", "https://")):
        raise UsageError(f"--url must be an http:// or https:// URL, not {url!r}")
    if args.retries < 0:
        raise UsageError("--retries must be 0 or more")
    return C3DSimClient(url, key, timeout=args.timeout, retries=args.retries)


@contextmanager
def service_errors() -> Iterator[None]:
    """The client's errors as one-line command errors."""
    from client import ApiError, ClientError

    try:
        yield
    except ApiError as exc:
        raise BadInput(f"the service answered {exc.status} {exc.code}: {exc.detail}") from exc
    except ClientError as exc:
        raise CommandError(str(exc)) from exc


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    submit = commands.add_parser(
        "submit",
        help="ask the service to compare two stored recordings",
        description="Queue a comparison of two recordings stored on the service and print its id.",
    )
    submit.add_argument("reference", metavar="REF_ID", help="the reference recording's id")
    submit.add_argument("candidate", metavar="CAND_ID", help="the candidate recording's id")
    submit.add_argument(
        "--options",
        metavar="JSON",
        help="the comparison's options as JSON, or @FILE to read them from a file "
        "(default: the paper's frame-by-frame comparison)",
    )
    submit.add_argument("--callback-url", help="where the service posts the outcome")
    submit.add_argument(
        "--idempotency-key", help="the same key again returns the same comparison, not a new one"
    )
    add_connection_arguments(submit)
    submit.set_defaults(run=run_submit)

    wait = commands.add_parser(
        "wait",
        help="wait for a comparison to finish",
        description="Wait until the comparison has succeeded (exit 0) or failed (exit 1), "
        "showing its status.",
    )
    wait.add_argument("comparison", metavar="ID")
    wait.add_argument(
        "--timeout-s",
        dest="wait_timeout_s",
        type=float,
        default=600.0,
        help="give up (exit 1) after this many seconds (default: 600)",
    )
    wait.add_argument("--json", action="store_true", help="print the comparison as JSON")
    add_connection_arguments(wait)
    wait.set_defaults(run=run_wait)

    results = commands.add_parser(
        "results",
        help="show a comparison's result",
        description="Print the result of a comparison that has succeeded: a table (pooled "
        "indicators, per axis, per marker), the result JSON, or per-marker CSV.",
    )
    results.add_argument("comparison", metavar="ID")
    results.add_argument(
        "--format",
        choices=("table", "json", "csv"),
        default="table",
        help="table (default), json (as `c3dsim compare --json`) or csv (one row per marker: "
        + ", ".join(CSV_COLUMNS)
        + ")",
    )
    add_connection_arguments(results)
    results.set_defaults(run=run_results)


def run_submit(args: argparse.Namespace) -> int:
    options = options_argument(args.options)
    with connect(args) as client, service_errors():
        comparison = client.create_comparison(
            args.reference,
            args.candidate,
            options,
            callback_url=args.callback_url,
            idempotency_key=args.idempotency_key,
        )
    print(comparison.id)
    return 0


def run_wait(args: argparse.Namespace) -> int:
    with connect(args) as client, service_errors():
        comparison = _wait_showing_status(client, args.comparison, args.wait_timeout_s)
    if args.json:
        print_json(comparison.model_dump(mode="json"))
    if comparison.status == "failed":
        error = comparison.error
        what = f"{error.code}: {error.message}" if error else "no reason given"
        print(f"comparison {comparison.id} failed: {what}", file=sys.stderr)
        return 1
    if not args.json:
        print(_summary_line(comparison))
    return 0


def _wait_showing_status(client: C3DSimClient, comparison_id: str, timeout_s: float) -> Comparison:
    """Wait, with a spinner on a terminal and a line per status change otherwise."""

    seen: list[str] = []

    def plain(comparison: Comparison) -> None:
        if not seen or seen[-1] != comparison.status:
            seen.append(comparison.status)
            print(f"comparison {comparison.id}: {comparison.status}", file=sys.stderr)

    if not sys.stderr.isatty():
        return client.wait_for_comparison(comparison_id, timeout_s=timeout_s, on_progress=plain)

    from rich.console import Console

    console = Console(stderr=True)
    with console.status(f"comparison {comparison_id}: asking") as status:

        def spinner(comparison: Comparison) -> None:
            status.update(f"comparison {comparison.id}: {comparison.status}")

        return client.wait_for_comparison(comparison_id, timeout_s=timeout_s, on_progress=spinner)


def _summary_line(comparison: Comparison) -> str:
    found = comparison.indicators
    if found is None:
        return f"comparison {comparison.id}: {comparison.status}"
    return (
        f"comparison {comparison.id}: {comparison.status}, pearson r "
        f"{number(found.pearson, '.6f')}, MSE {number(found.mse, '.6g')} mm^2, "
        f"RMSE {number(found.rmse, '.6g')} mm, coverage {number(found.coverage, '.3f')}"
    )


def run_results(args: argparse.Namespace) -> int:
    with connect(args) as client, service_errors():
        comparison = client.get_comparison(args.comparison)
    if comparison.status == "failed":
        error = comparison.error
        what = f"{error.code}: {error.message}" if error else "no reason given"
        raise BadInput(f"comparison {comparison.id} failed: {what}")
    if comparison.result is None:
        raise BadInput(
            f"comparison {comparison.id} is {comparison.status}: no result yet "
            f"(`c3dsim wait {comparison.id}` first)"
        )
    if args.format == "json":
        print_json(comparison.result)
    elif args.format == "csv":
        write_csv(comparison.result)
    else:
        print("\n".join(render_table(comparison)))
    return 0


def csv_rows(result: dict[str, Any]) -> list[list[str]]:
    """One row per marker (``CSV_COLUMNS``); an undefined value is an empty cell."""
    from services.results.legacy import read_result

    rows = []
    for marker in read_result(result).per_marker:
        row = [
            marker.label,
            *(_cell(value) for value in (marker.pearson, marker.mse, marker.rmse)),
            _cell(marker.frames),
        ]
        for a, _ in enumerate(AXES):
            row += [_cell(marker.per_axis.pearson[a]), _cell(marker.per_axis.mse[a])]
        rows.append(row)
    return rows


def _cell(value: object) -> str:
    # repr of a float is its shortest exact form: the CSV reads back to the same number.
    return "" if value is None else repr(value)


def write_csv(result: dict[str, Any]) -> None:
    writer = csv.writer(sys.stdout, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    writer.writerows(csv_rows(result))


def render_table(comparison: Comparison) -> list[str]:
    """The report ``c3dsim compare`` prints, headed by the comparison; recordings by id."""
    from cli.compare import render
    from services.results.legacy import read_result

    assert comparison.result is not None
    head = [f"comparison {comparison.id}: {comparison.status}"]
    if comparison.algorithm_version:
        head[0] += f" (algorithm {comparison.algorithm_version})"
    # render() names each recording by its path; here the recording's id says which it is.
    reference = Path(str(comparison.reference_id or "(deleted)"))
    candidate = Path(str(comparison.candidate_id or "(deleted)"))
    result = read_result(comparison.result)
    return [*head, *render(result, reference=reference, candidate=candidate)]
