"""What the commands share: how failures are typed, how numbers are shown, ``--options``."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any


class CommandError(Exception):
    """A failure to report as one line on stderr; ``exit_code`` says whose fault it is."""

    exit_code = 1

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class BadInput(CommandError):
    """The files given cannot be used (missing, not C3D, nothing in common)."""


class UsageError(CommandError):
    """The options given make no sense (same code as argparse's own usage errors)."""

    exit_code = 2


def _plain(value: object) -> object:
    # numpy scalars (np.int64 is not an int) that slipped into a result. Imported
    # here: --help need not load numpy.
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def print_json(data: Any) -> None:
    try:
        text = json.dumps(data, indent=2, allow_nan=False, default=_plain)
    except ValueError as exc:
        # A NaN or infinity would make the output invalid JSON for other tools.
        raise BadInput(f"the result holds a value JSON cannot represent: {exc}") from exc
    sys.stdout.write(text + "\n")


def number(value: float | None, spec: str) -> str:
    if value is None or not math.isfinite(value):
        return "n/a"
    return format(value, spec)


def table(header: list[str], rows: list[list[str]], *, indent: str = "  ") -> list[str]:
    """Left-aligned text columns; the last column is not padded."""
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header) - 1)]
    lines = []
    for row in [header, *rows]:
        cells = [cell.ljust(width) for cell, width in zip(row, widths, strict=False)]
        lines.append((indent + "  ".join([*cells, row[-1]])).rstrip())
    return lines


def options_argument(text: str | None) -> dict[str, Any] | None:
    """``--options``: a JSON object, or ``@FILE`` holding one; None when not given."""
    if text is None:
        return None
    if text.startswith("@"):
        try:
            text = Path(text[1:]).read_text(encoding="utf-8")
        except OSError as exc:
            raise BadInput(f"cannot read the options file {text[1:]}: {exc.strerror}") from exc
    try:
        options = json.loads(text)
    except ValueError as exc:
        raise BadInput(f"--options is not JSON: {exc}") from None
    if not isinstance(options, dict):
        raise BadInput("--options must be a JSON object")
    return options
