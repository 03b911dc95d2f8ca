"""Which part of each recording is compared: time windows, marker map, subset, weights.

A label in the options names a marker as the file stores it (``LASI``) or by its
match key (``lasi``, without a subject prefix); see ``services.c3d.labels``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.analysis.errors import OptionsNotApplicable
from services.c3d.labels import match_keys
from services.c3d.recording import Event, Recording
from services.errors import FieldError
from services.indicators.matching import quoted_labels
from services.options import ComparisonOptionsV2, MarkerOptions, WindowOptions


@dataclass(frozen=True, slots=True)
class Window:
    """The frames kept, ``start`` inclusive and ``stop`` exclusive, of the recording as read."""

    start: int
    stop: int

    def to_dict(self, rate_hz: float) -> dict[str, float | int]:
        return {
            "start_frame": self.start,
            "end_frame": self.stop - 1,
            "start_s": self.start / rate_hz,
            "end_s": (self.stop - 1) / rate_hz,
        }


def find_marker(recording: Recording, label: str) -> int | None:
    """The column of the marker named ``label`` (as stored, or by its match key)."""
    if label in recording.labels:
        return recording.labels.index(label)
    key = match_keys([label])[0]
    return recording.match_keys.index(key) if key in recording.match_keys else None


def apply_window(
    recording: Recording, window: WindowOptions, role: str
) -> tuple[Recording, Window]:
    """The recording cut to ``[start_s, end_s]`` (seconds from its first stored frame).

    Events move with the frames; an event outside the window keeps its time but its
    frame falls outside the arrays, as for any event outside the stored capture.
    """
    frames = recording.frames
    start = 0 if window.start_s is None else math.ceil(window.start_s * recording.rate_hz - 1e-9)
    stop = frames if window.end_s is None else math.floor(window.end_s * recording.rate_hz + 1e-9)
    stop = min(stop + (0 if window.end_s is None else 1), frames)
    if start >= frames or stop - start < 2:
        raise OptionsNotApplicable(
            f"The {role}'s window ({_describe(window)}) keeps fewer than 2 of its {frames} frames "
            f"({frames / recording.rate_hz:.3f} s at {recording.rate_hz:g} Hz)."
        )
    if start == 0 and stop == frames:
        return recording, Window(0, frames)
    cut = dataclasses.replace(
        recording,
        positions_mm=recording.positions_mm[start:stop],
        first_frame=recording.first_frame + start,
        events=tuple(dataclasses.replace(e, frame=e.frame - start) for e in recording.events),
    )
    return cut, Window(start, stop)


def _describe(window: WindowOptions) -> str:
    return f"start_s={window.start_s}, end_s={window.end_s}"


@dataclass(frozen=True, slots=True)
class Selection:
    """The two recordings restricted to the markers compared, keyed so that they pair up."""

    reference: Recording
    candidate: Recording
    weights: dict[str, float]  # the reference's match key -> weight; missing keys weigh 1


def select_markers(reference: Recording, candidate: Recording, options: MarkerOptions) -> Selection:
    """Apply the label map, the subset and the weights.

    The map renames, for pairing only, each mapped candidate marker to its
    reference label's key. Raises ``OptionsNotApplicable`` naming a label that
    a recording does not have.
    """
    cand_keys = list(candidate.match_keys)
    for ref_label, cand_label in options.map.items():
        ref_column = _require(reference, ref_label, "reference", "markers.map")
        cand_column = _require(candidate, cand_label, "candidate", "markers.map")
        target = reference.match_keys[ref_column]
        # A candidate marker that already bears the target key gives it up.
        for column, key in enumerate(cand_keys):
            if key == target and column != cand_column:
                cand_keys[column] = f"{key}#unmapped"
        cand_keys[cand_column] = target
    if len(set(cand_keys)) != len(cand_keys):
        raise OptionsNotApplicable(
            "markers.map pairs two candidate markers with one reference label"
        )
    candidate = dataclasses.replace(candidate, match_keys=tuple(cand_keys))

    if options.subset is not None:
        columns = [
            _require(reference, label, "reference", "markers.subset") for label in options.subset
        ]
        reference = _keep_columns(reference, sorted(set(columns)))

    weights: dict[str, float] = {}
    for label, weight in options.weights.items():
        column = _require(reference, label, "reference", "markers.weights")
        weights[reference.match_keys[column]] = weight
    return Selection(reference, candidate, weights)


def weights_for(keys: Sequence[str], weights: dict[str, float]) -> np.ndarray | None:
    """Per paired marker weights in pairing order; None when every weight is 1."""
    if not weights:
        return None
    found = np.array([weights.get(key, 1.0) for key in keys], dtype=np.float64)
    if not np.any(found > 0):
        raise OptionsNotApplicable("markers.weights gives every compared marker a weight of 0")
    return found


def _require(recording: Recording, label: str, role: str, option: str) -> int:
    column = find_marker(recording, label)
    key = match_keys([label])[0]
    aside = [p for p in recording.set_aside if p.reason == "model_point"]
    if column is None and any(label == p.label or key == match_keys([p.label])[0] for p in aside):
        raise OptionsNotApplicable(
            f"{option} names {label!r}, which the {role} holds as a model point (a segment "
            "frame or centre of mass), set aside; markers.model_points 'keep' compares it."
        )
    if column is None:
        raise OptionsNotApplicable(
            f"{option} names {label!r}, which the {role} does not have; its markers are "
            f"{quoted_labels(recording.labels)}."
        )
    return column


def _keep_columns(recording: Recording, columns: list[int]) -> Recording:
    return dataclasses.replace(
        recording,
        positions_mm=recording.positions_mm[:, columns],
        labels=tuple(recording.labels[c] for c in columns),
        match_keys=tuple(recording.match_keys[c] for c in columns),
    )


def rescale_events(events: Sequence[Event], factor: float) -> tuple[Event, ...]:
    """Events with their frames moved to a rate ``factor`` times the original."""
    return tuple(dataclasses.replace(e, frame=round(e.frame * factor)) for e in events)


def unknown_labels(
    options: ComparisonOptionsV2, reference_labels: Sequence[str], candidate_labels: Sequence[str]
) -> list[FieldError]:
    """The options' marker labels that the two recordings lack, as fields to name in a 422.

    Checked when a comparison is requested, against the labels stored with each
    recording, so a typo is refused at once rather than failing the comparison later.
    """
    ref_known = _known(reference_labels)
    cand_known = _known(candidate_labels)
    problems: list[FieldError] = []

    def check(field: str, label: str, known: set[str], role: str) -> None:
        if label not in known and match_keys([label])[0] not in known:
            problems.append(FieldError(field=field, message=f"the {role} has no marker {label!r}"))

    markers = options.markers
    for ref_label, cand_label in markers.map.items():
        check(f"markers.map.{ref_label}", ref_label, ref_known, "reference")
        check(f"markers.map.{ref_label}", cand_label, cand_known, "candidate")
    for index, label in enumerate(markers.subset or ()):
        check(f"markers.subset.{index}", label, ref_known, "reference")
    for label in markers.weights:
        check(f"markers.weights.{label}", label, ref_known, "reference")
    named: list[tuple[str, str]] = []
    marker = options.cycles.marker
    if options.cycles.mode in ("marker", "auto") and marker is not None:
        named.append(("cycles.marker", marker))
    if options.rowing is not None and options.rowing.handle is not None:
        named.append(("rowing.handle", options.rowing.handle))
    for field, label in named:
        check(field, label, ref_known, "reference")
        # Under auto_map the candidate's name for it is known only once paired.
        if label in markers.map or not markers.auto_map:
            check(field, markers.map.get(label, label), cand_known, "candidate")
    return problems


def _known(labels: Sequence[str]) -> set[str]:
    return set(labels) | set(match_keys(list(labels)))
