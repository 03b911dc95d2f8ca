"""Which comparisons or recordings a recompute, compare-again or reparse batch takes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from services.comparison_lifecycle import ComparisonStatus


@dataclass(frozen=True, slots=True)
class ComparisonSelection:
    """Which finished comparisons to recompute; every filter given must match."""

    subject: str | None = None  # of the reference or the candidate
    session: str | None = None  # of the reference or the candidate
    status: ComparisonStatus | None = None  # succeeded or failed; None: either
    algorithm_version_not: str | None = None
    older_than_current: bool = False  # current result not ALGORITHM_VERSION (or none)


@dataclass(frozen=True, slots=True)
class RecordingSelection:
    """Which recordings to parse again; every filter given must match."""

    subject: str | None = None
    session: str | None = None
    reader_version_not: str | None = None
    outdated: bool = False  # parsed by another version of its reader than this one
    recompute: bool = False  # then run each one's finished comparisons again (batch items too)


def plain(selection: ComparisonSelection | RecordingSelection) -> dict[str, Any]:
    """The filters given (None and False left out), as stored with the batch."""
    fields = {name: getattr(selection, name) for name in selection.__dataclass_fields__}
    return {name: value for name, value in fields.items() if value not in (None, False)}
