"""Why two recordings could not be compared, as types the API and CLI map to messages.

Every error carries a stable ``code`` (for machines) and a message written for the
person who chose the two files, naming what was tried.
"""

from __future__ import annotations


class NothingToCompare(Exception):
    """The two recordings have no (frame, marker) sample in common."""

    code = "nothing_to_compare"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def __reduce__(self) -> tuple[type[NothingToCompare], tuple[str]]:
        # Errors may cross a process boundary (worker -> API) by pickling; keep
        # them constructible from the message alone.
        return (type(self), (self.message,))


class NoCommonMarkers(NothingToCompare):
    """No marker label (after normalisation) appears in both recordings."""

    code = "no_common_markers"


class NoOverlappingSamples(NothingToCompare):
    """Markers are shared, but never present in the same frame of both recordings."""

    code = "no_overlapping_samples"
