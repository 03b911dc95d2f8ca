"""Which marker column of the candidate goes with which column of the reference."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.c3d.recording import Recording
from services.indicators.errors import NoCommonMarkers

_LISTED = 8  # labels quoted in an error message before "..."


@dataclass(frozen=True, slots=True, eq=False)
class MarkerPairs:
    """Matched marker columns, in reference order.

    ``reference_columns[j]`` and ``candidate_columns[j]`` index axis 1 of the two
    ``positions_mm`` arrays; both are ``(matched,)`` ``uintp`` arrays, unsigned so
    the compiled kernel needs no negative-index wraparound on every read.
    """

    reference_columns: np.ndarray
    candidate_columns: np.ndarray
    labels: tuple[str, ...]  # the reference's display labels of the matched markers
    unmatched_reference: tuple[str, ...]  # display labels, reference order
    unmatched_candidate: tuple[str, ...]  # display labels, candidate order

    @property
    def count(self) -> int:
        return len(self.labels)


def pair_markers(reference: Recording, candidate: Recording) -> MarkerPairs:
    """Pair markers whose ``match_keys`` are equal; their order in the files is irrelevant.

    Raises ``NoCommonMarkers`` when no key is shared, and ``ValueError`` when a
    recording's keys are not unique (the reader guarantees they are).
    """
    ref_keys, cand_keys = reference.match_keys, candidate.match_keys
    cand_column = {key: column for column, key in enumerate(cand_keys)}
    if len(cand_column) != len(cand_keys) or len(set(ref_keys)) != len(ref_keys):
        raise ValueError("match_keys must be unique within a recording")

    ref_columns: list[int] = []
    cand_columns: list[int] = []
    unmatched_reference: list[str] = []
    for column, key in enumerate(ref_keys):
        other = cand_column.get(key)
        if other is None:
            unmatched_reference.append(reference.labels[column])
        else:
            ref_columns.append(column)
            cand_columns.append(other)
    if not ref_columns:
        raise NoCommonMarkers(
            "The two recordings share no marker label: the reference has "
            f"{len(ref_keys)} markers ({quoted_labels(reference.labels)}) and the candidate "
            f"{len(cand_keys)} ({quoted_labels(candidate.labels)}). Labels are compared "
            "without case and subject prefixes."
        )
    matched = set(cand_columns)
    return MarkerPairs(
        reference_columns=np.array(ref_columns, dtype=np.uintp),
        candidate_columns=np.array(cand_columns, dtype=np.uintp),
        labels=tuple(reference.labels[c] for c in ref_columns),
        unmatched_reference=tuple(unmatched_reference),
        unmatched_candidate=tuple(
            label for column, label in enumerate(candidate.labels) if column not in matched
        ),
    )


def quoted_labels(labels: tuple[str, ...]) -> str:
    """The first few labels, for a message: ``"LASI, RASI, ..."``."""
    if not labels:
        return "none"
    shown = ", ".join(labels[:_LISTED])
    return shown + (", ..." if len(labels) > _LISTED else "")
