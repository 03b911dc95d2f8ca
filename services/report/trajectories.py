"""The trajectories a report draws: chosen markers of both recordings, on one clock.

The clock is the reference's, in seconds from the first frame compared (its
window's start when the options cut one). The candidate is placed on it as the
comparison paired the frames: index by index, or shifted by the lag that the
comparison found (``alignment.time.mode == "lag"``). Frames are drawn as the
files recorded them, before any gap filling, filtering or spatial alignment:
the report shows the data, the numbers say what the comparison made of it.
DTW and cycle-by-cycle comparisons pair frames in ways one shared clock
cannot show; their trajectories are drawn index by index and the note says so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.analysis.selection import select_markers
from services.c3d.recording import Recording
from services.indicators.matching import pair_markers
from services.options import ComparisonOptionsV2
from services.results.model import ComparisonResult, LagAlignment, WindowFrames


@dataclass(frozen=True, slots=True)
class MarkerTrace:
    """One marker of both recordings: times (s, the reference's clock) and positions (mm)."""

    label: str  # the label the result uses (the reference's)
    reference_t_s: np.ndarray  # (n_ref,)
    reference_mm: np.ndarray  # (n_ref, 3), NaN = missing
    candidate_t_s: np.ndarray  # (n_cand,)
    candidate_mm: np.ndarray  # (n_cand, 3)


@dataclass(frozen=True, slots=True)
class Traces:
    markers: tuple[MarkerTrace, ...]
    span_s: tuple[float, float]  # the stretch of the reference's clock both recordings cover
    note: str  # how the candidate was placed on the reference's clock, for a person


def aligned_traces(
    reference: Recording,
    candidate: Recording,
    result: ComparisonResult,
    options: ComparisonOptionsV2,
    labels: Sequence[str],
) -> Traces:
    """The markers ``labels`` (as the result names them) of both recordings, aligned in time.

    Markers are paired as the comparison paired them (label map and subset
    applied, then match keys; with ``markers.auto_map``, the pairs the result
    lists stand for the map, as they did in the comparison). Raises
    ``KeyError`` for a label not paired.
    """
    markers = options.markers
    if result.markers is not None:
        markers = markers.model_copy(
            update={"map": {p.reference: p.candidate for p in result.markers.pairs}}
        )
    selection = select_markers(reference, candidate, markers)
    pairs = pair_markers(selection.reference, selection.candidate)
    columns = {
        label: (int(r), int(c))
        for label, r, c in zip(
            pairs.labels, pairs.reference_columns, pairs.candidate_columns, strict=True
        )
    }
    ref_rate = float(reference.rate_hz)
    cand_rate = float(candidate.rate_hz)
    resampled = options.preprocess.resample and not math.isclose(ref_rate, cand_rate, rel_tol=1e-9)
    if not resampled:
        # Without resampling frames pair index by index whatever the rates: the
        # candidate's frame j is drawn where the reference's frame j is.
        cand_rate = ref_rate
    windows = result.window
    ref_start, ref_stop = _window(windows.reference if windows else None, reference.frames)
    cand_start, cand_stop = _window(windows.candidate if windows else None, candidate.frames)

    time = result.alignment.time
    mode = time.mode
    lag_s = 0.0
    if isinstance(time, LagAlignment):
        lag_s = time.lag_s
        note = (
            f"The candidate is shifted by the lag the comparison found "
            f"({time.lag_frames} frames, {lag_s:.3f} s): its frame i + lag is drawn "
            "at the reference's frame i."
        )
    elif mode in ("dtw", "cycles"):
        what = "a time-warping path" if mode == "dtw" else "cycle by cycle"
        note = (
            f"The comparison paired frames along {what}; the trajectories here are drawn "
            "frame by frame from the start of each recording, without that pairing."
        )
    else:
        note = "Frames are paired index by index from the first frame compared, as compared."
    if resampled:
        note += f" The candidate ({candidate.rate_hz:g} Hz) is drawn at its own times."

    ref_t = (np.arange(ref_start, ref_stop) - ref_start) / ref_rate
    cand_t = (np.arange(cand_start, cand_stop) - cand_start) / cand_rate - lag_s
    span = (max(0.0, float(cand_t[0])), min(float(ref_t[-1]), float(cand_t[-1])))
    if span[1] < span[0]:  # no overlap at all: show each whole
        span = (min(0.0, float(cand_t[0])), max(float(ref_t[-1]), float(cand_t[-1])))
    ref_keep = (ref_t >= span[0] - 1e-9) & (ref_t <= span[1] + 1e-9)
    cand_keep = (cand_t >= span[0] - 1e-9) & (cand_t <= span[1] + 1e-9)

    traces = []
    for label in labels:
        ref_column, cand_column = columns[label]
        ref_xyz = selection.reference.positions_mm[ref_start:ref_stop, ref_column]
        cand_xyz = selection.candidate.positions_mm[cand_start:cand_stop, cand_column]
        traces.append(
            MarkerTrace(
                label=label,
                reference_t_s=ref_t[ref_keep],
                reference_mm=ref_xyz[ref_keep],
                candidate_t_s=cand_t[cand_keep],
                candidate_mm=cand_xyz[cand_keep],
            )
        )
    return Traces(markers=tuple(traces), span_s=span, note=note)


def _window(window: WindowFrames | None, frames: int) -> tuple[int, int]:
    """The frames ``[start, stop)`` a result's window section kept (all without one)."""
    if not window:
        return 0, frames
    start = window.start_frame
    stop = window.end_frame + 1
    return max(0, min(start, frames - 1)), max(1, min(stop, frames))
