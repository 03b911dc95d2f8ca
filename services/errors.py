"""What the domain operations refuse, as types the API maps to responses.

Each error has a stable ``code`` and a ``message`` for a person.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass


class DomainError(Exception):
    code = "domain_error"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class RecordingNotFound(DomainError):
    code = "recording_not_found"

    def __init__(self, recording_id: uuid.UUID) -> None:
        super().__init__(f"no recording {recording_id}")
        self.recording_id = recording_id


class ComparisonNotFound(DomainError):
    code = "comparison_not_found"

    def __init__(self, comparison_id: uuid.UUID) -> None:
        super().__init__(f"no comparison {comparison_id}")
        self.comparison_id = comparison_id


@dataclass(frozen=True, slots=True)
class FieldError:
    field: str  # dotted path inside the options, "method" or "" for the whole object
    message: str


class InvalidOptions(DomainError):
    """The comparison options do not validate; ``errors`` names each bad field."""

    code = "invalid_options"

    def __init__(self, errors: Sequence[FieldError]) -> None:
        listed = "; ".join(f"{e.field or 'options'}: {e.message}" for e in errors)
        super().__init__(f"invalid comparison options: {listed}")
        self.errors = tuple(errors)


class InvalidCursor(DomainError):
    """A page cursor that this listing did not hand out."""

    code = "invalid_cursor"

    def __init__(self) -> None:
        super().__init__("the cursor is not one this listing handed out (or its sort changed)")


class InvalidSort(DomainError):
    code = "invalid_sort"

    def __init__(self, sort: str, allowed: Sequence[str]) -> None:
        super().__init__(f"cannot sort by {sort!r}; use one of {', '.join(allowed)}")
        self.sort = sort
        self.allowed = tuple(allowed)
