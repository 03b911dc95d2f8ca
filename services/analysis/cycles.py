"""Split a recording of a cyclic movement into its cycles, and time-normalise them.

Conventions:

* A ``Cycle`` is a pair of frame indices into ``positions_mm`` (0 = first stored
  frame). It covers frames ``start..end`` inclusive, and ``end`` is the next
  cycle's ``start``: consecutive cycles share their boundary frame. Only whole
  cycles are returned (a boundary at both ends), so the movement before the
  first boundary and after the last one is left out. Where the marker method
  drops a cycle (it spans a long gap), the cycles either side are not adjacent.
* From events (gait): boundaries are the frames of consecutive events with one
  label and one context, e.g. right foot strike to right foot strike.
* From a marker (rowing, cycling, wheelchair propulsion, or gait without
  events): boundaries are the minima of the marker's position projected on a
  unit axis of the lab frame, ``p(t) . axis``. With the axis pointing from the
  flywheel towards the rower, the handle's minima are the catches.
* ``normalise_cycles`` resamples each cycle to 101 instants, 0 % at ``start``
  and 100 % at ``end``.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, Literal

import numpy as np

from services.c3d.labels import match_keys, strip_prefix
from services.c3d.recording import Event, Recording
from services.indicators.errors import NothingToCompare
from services.indicators.matching import quoted_labels

Axis = Literal["auto", "x", "y", "z", "-x", "-y", "-z"]
Mode = Literal["auto", "events", "marker"]

# A marker must be seen in this share of frames to be chosen automatically.
MIN_PRESENT_FRACTION = 0.9
# Gaps up to this long are bridged linearly and trusted; longer ones are bridged
# too (the filter needs a gap-free signal) but no boundary is taken inside them
# and no cycle is kept across them.
MAX_TRUSTED_GAP_S = 0.25
# Low-pass cut-off: well above the fundamental of human cyclic movements
# (< 2 Hz) and their first few harmonics, well below marker jitter.
CUTOFF_HZ = 6.0
# The period is the first autocorrelation peak reaching this share of the
# highest one: the highest is often at the period, but in a long recording a
# multiple of it may be marginally higher, and the first of them is the period.
MAJOR_PEAK_SHARE = 0.8
# Below this (normalised, biased) autocorrelation the projection is not periodic.
MIN_PERIODICITY = 0.2
# Boundaries are at least this share of the period apart (allows +-40 % jitter).
DISTANCE_SHARE = 0.6
# A minimum counts when its prominence reaches this share of the projection's
# 1st-99th percentile range: small dips within a cycle stay below it.
PROMINENCE_SHARE = 0.25
# The automatic choice is the widest-moving marker whose periodicity reaches this
# share of the best one.
CLEAR_SHARE = 0.9
# Among automatically considered markers, only those moving at least this share
# of the largest movement compete (a still marker's noise can look periodic).
MIN_RANGE_SHARE = 0.25

_LAB_AXES: dict[str, tuple[float, float, float]] = {
    "x": (1.0, 0.0, 0.0),
    "y": (0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 1.0),
    "-x": (-1.0, 0.0, 0.0),
    "-y": (0.0, -1.0, 0.0),
    "-z": (0.0, 0.0, -1.0),
}


class NoCycles(NothingToCompare):
    """A recording could not be split into at least one whole cycle.

    A ``NothingToCompare``, so the worker records the comparison as failed with
    this ``code``; it pickles from its message alone, like its base.
    """

    code = "no_cycles"


@dataclass(frozen=True, slots=True)
class Cycle:
    """Frames ``start..end`` inclusive of the recording's arrays; ``end`` starts the next."""

    start: int
    end: int


@dataclass(frozen=True)
class CycleDetection:
    """The cycles found, how, and what the method settled on (``detail``, JSON-ready)."""

    cycles: tuple[Cycle, ...]
    source: Literal["events", "marker", "whole"]
    detail: Mapping[str, Any]

    def to_dict(self, rate_hz: float) -> dict[str, Any]:
        """JSON-ready; ``start_s`` counts from the first stored frame."""
        return {
            "count": len(self.cycles),
            "source": self.source,
            "detail": dict(self.detail),
            "cycles": [
                {
                    "start": c.start,
                    "end": c.end,
                    "start_s": c.start / rate_hz,
                    "duration_s": (c.end - c.start) / rate_hz,
                }
                for c in self.cycles
            ],
        }


def whole_recording(recording: Recording, reason: str | None = None) -> CycleDetection:
    """The whole recording as one cycle: a discrete movement (a landing, a cut) time-normalised
    from its first frame to its last, as such trials are compared."""
    detail: dict[str, Any] = {} if reason is None else {"why": reason}
    return CycleDetection((Cycle(0, recording.frames - 1),), "whole", detail)


# --- events ----------------------------------------------------------------------------


def _context_rank(context: str) -> tuple[int, str]:
    # Ties between contexts: Right, then Left, then the rest alphabetically.
    folded = context.casefold()
    return ({"right": 0, "left": 1}.get(folded, 2), folded)


def _describe_events(events: Sequence[Event]) -> str:
    if not events:
        return "the recording has no events"
    counts = Counter((e.label, e.context) for e in events)
    listed = ", ".join(f"'{label}' ({context}) x{n}" for (label, context), n in counts.items())
    return f"the recording's events: {listed}"


def cycles_from_events(
    recording: Recording, label: str = "Foot Strike", context: str | None = None
) -> CycleDetection:
    """Cycles between consecutive events named ``label`` with context ``context``.

    Label and context are compared without case. ``context=None`` takes the
    context with the most such events (ties: Right, Left, then alphabetical).
    Events outside ``[0, frames)`` are ignored, and events on one frame count
    once. Raises ``NoCycles`` with fewer than 2 usable events.
    """
    wanted = label.strip().casefold()
    named = [e for e in recording.events if e.label.strip().casefold() == wanted]
    usable = [e for e in named if 0 <= e.frame < recording.frames]
    if not usable:
        outside = len(named)
        raise NoCycles(
            f"found no '{label}' event within the recorded frames"
            + (f" ({outside} lie outside them)" if outside else "")
            + f"; {_describe_events(recording.events)}"
        )
    by_context: dict[str, list[Event]] = {}
    for event in usable:
        by_context.setdefault(event.context.strip(), []).append(event)
    if context is None:
        chosen = min(by_context, key=lambda c: (-len(by_context[c]), *_context_rank(c)))
    else:
        folded = context.strip().casefold()
        matches = [c for c in by_context if c.casefold() == folded]
        if not matches:
            found = ", ".join(f"'{c}' x{len(v)}" for c, v in by_context.items())
            raise NoCycles(
                f"found no '{label}' event with context '{context}' (contexts found: {found})"
            )
        chosen = matches[0]
    frames = sorted({e.frame for e in by_context[chosen]})
    if len(frames) < 2:
        raise NoCycles(
            f"found {len(frames)} '{label}' event with context '{chosen}' within the "
            "recorded frames; need at least 2 to make a cycle"
        )
    cycles = tuple(Cycle(a, b) for a, b in itertools.pairwise(frames))
    return CycleDetection(
        cycles=cycles,
        source="events",
        detail={
            "label": by_context[chosen][0].label,
            "context": chosen,
            "events": len(frames),
            "events_outside_recording": len(named) - len(usable),
            "median_period_s": float(np.median(np.diff(frames))) / recording.rate_hz,
        },
    )


# --- marker ----------------------------------------------------------------------------


def _marker_column(recording: Recording, marker: str) -> int:
    """The column of ``marker``: its label as stored or its match key, without case."""
    query = marker.strip().casefold()
    for column, label in enumerate(recording.labels):
        if label.strip().casefold() == query:
            return column
    # The same normalisation that pairs markers across files (prefix removed).
    keys = {query, match_keys([query])[0], strip_prefix(query)[1]}
    for column, key in enumerate(recording.match_keys):
        if key in keys:
            return column
    raise NoCycles(
        f"no marker '{marker}' in the recording (it has {recording.markers}: "
        f"{quoted_labels(recording.labels)})"
    )


@dataclass(frozen=True, slots=True)
class _Trace:
    """A marker's projection prepared for detection, shape ``(frames,)`` each."""

    smooth_mm: np.ndarray  # gap-bridged, low-passed projection
    untrusted: np.ndarray  # bool: inside a long or edge gap
    axis: np.ndarray  # (3,) unit vector, lab frame


def _principal_axis(xyz: np.ndarray) -> np.ndarray:
    """First principal component of ``(n, 3)`` samples, largest-magnitude component positive.

    The sign rule makes the orientation depend only on the direction of
    movement, so two recordings in one lab frame get the same axis.
    """
    centred = xyz - xyz.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    axis: np.ndarray = vectors[:, -1]
    if axis[np.argmax(np.abs(axis))] < 0:
        axis = -axis
    return axis


STILL_MM: Final = 1e-3


def _detrended(xyz: np.ndarray, present: np.ndarray) -> np.ndarray:
    """``xyz`` less its least-squares straight line in time, fitted on the present frames."""
    t = np.arange(xyz.shape[0], dtype=np.float64)
    design = np.stack([t[present], np.ones(int(present.sum()))], axis=1)
    coefficients, *_ = np.linalg.lstsq(design, xyz[present], rcond=None)
    trend: np.ndarray = np.stack([t, np.ones_like(t)], axis=1) @ coefficients
    detrended: np.ndarray = xyz - trend
    return detrended


def _bridge(values: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Linearly bridged copy of ``values`` (edges held) and the untrusted mask."""
    missing = np.isnan(values)
    frames = values.shape[0]
    index = np.arange(frames)
    filled = np.interp(index, index[~missing], values[~missing])
    # Run-length the gaps to find the long ones and those touching an edge.
    edges = np.diff(np.concatenate(([0], missing.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    untrusted = np.zeros(frames, dtype=bool)
    longest = MAX_TRUSTED_GAP_S * rate_hz
    for start, end in zip(starts, ends, strict=True):
        if end - start > longest or start == 0 or end == frames:
            untrusted[start:end] = True
    return filled, untrusted


def _trace(recording: Recording, column: int, axis: Axis) -> _Trace:
    from scipy import signal  # on use: scipy.signal costs seconds to import

    xyz = recording.positions_mm[:, column, :]
    present = ~np.isnan(xyz[:, 0])
    if present.sum() < 2:
        raise NoCycles(f"marker '{recording.labels[column]}' is missing in almost every frame")
    # Without its straight-line drift: walking overground, a heel's main axis
    # would be the progression, which has no minima; in place this changes little.
    xyz = _detrended(xyz, present)
    unit = _principal_axis(xyz[present]) if axis == "auto" else np.array(_LAB_AXES[axis])
    filled, untrusted = _bridge(xyz @ unit, recording.rate_hz)
    nyquist = recording.rate_hz / 2.0
    # Zero-lag (forward-backward) Butterworth, so minima are not shifted in time.
    b, a = _smoothing_filter(min(CUTOFF_HZ, 0.8 * nyquist) / nyquist)
    smooth = signal.filtfilt(b, a, filled) if filled.shape[0] > 3 * max(len(a), len(b)) else filled
    return _Trace(smooth_mm=np.asarray(smooth, dtype=np.float64), untrusted=untrusted, axis=unit)


# Choosing the marker traces every candidate marker of both recordings (about a hundred
# traces per comparison), all at one rate: the filter is designed once per cutoff.
@functools.lru_cache(maxsize=64)
def _smoothing_filter(cutoff: float) -> tuple[np.ndarray, np.ndarray]:
    """The 2nd-order low-pass Butterworth ``(b, a)`` at ``cutoff`` (a fraction of Nyquist)."""
    from scipy import signal  # on use: scipy.signal costs seconds to import

    b, a = signal.butter(2, cutoff)
    b.setflags(write=False)  # shared by every caller
    a.setflags(write=False)
    return b, a


@dataclass(frozen=True, slots=True)
class _Period:
    frames: float  # refined to a fraction of a frame
    periodicity: float  # normalised autocorrelation at that lag, in (0, 1]


def _autocorrelation(values: np.ndarray) -> np.ndarray:
    """Biased autocorrelation of the detrended signal, 1 at lag 0, lags ``0..n-1``."""
    from scipy import signal  # on use: scipy.signal costs seconds to import

    centred = signal.detrend(values)
    n = centred.shape[0]
    spectrum = np.fft.rfft(centred, 2 * n)
    acf = np.fft.irfft(spectrum * np.conj(spectrum), 2 * n)[:n]
    if acf[0] <= 0.0:
        return np.zeros(n)
    return np.asarray(acf / acf[0])


def _period(
    values: np.ndarray, rate_hz: float, min_period_s: float | None, max_period_s: float | None
) -> _Period | None:
    """The period: the first major autocorrelation peak, or None if there is none.

    Lags searched: from ``min_period_s`` (default: where the autocorrelation
    first drops below zero, past the lag-0 lobe) to ``max_period_s`` capped at
    half the recording (two periods must fit).
    """
    from scipy import signal  # on use: scipy.signal costs seconds to import

    acf = _autocorrelation(values)
    n = acf.shape[0]
    if min_period_s is None:
        below = np.flatnonzero(acf < 0.0)
        low = int(below[0]) if below.size else 1
    else:
        low = max(1, math.ceil(min_period_s * rate_hz))
    high = n // 2 if max_period_s is None else min(n // 2, math.floor(max_period_s * rate_hz))
    if high - low < 2:
        return None
    peaks, _ = signal.find_peaks(acf[low - 1 : high + 2])
    lags = peaks + low - 1
    lags = lags[(lags >= low) & (lags <= high)]
    if lags.size == 0:
        return None
    heights = acf[lags]
    lag = int(lags[np.argmax(heights >= MAJOR_PEAK_SHARE * heights.max())])
    if acf[lag] < MIN_PERIODICITY:
        return None
    # Parabola through the peak and its neighbours: sub-frame period.
    left, mid, right = acf[lag - 1], acf[lag], acf[lag + 1]
    curvature = left - 2.0 * mid + right
    shift = 0.5 * (left - right) / curvature if curvature < 0.0 else 0.0
    return _Period(frames=lag + float(np.clip(shift, -0.5, 0.5)), periodicity=float(mid))


def _choose_marker(
    recording: Recording, axis: Axis, min_period_s: float | None, max_period_s: float | None
) -> int:
    """The widest-moving marker among the most periodic ones.

    Candidates: present in at least 90 % of frames and moving (1st-99th
    percentile range of the projection) at least a quarter as much as the most
    moving candidate. Their periodicity is the autocorrelation peak at the
    period (see ``_period``); of those within 90 % of the best periodicity, the
    one with the widest range wins (ties: first in file order).
    """
    present = (~np.isnan(recording.positions_mm[:, :, 0])).mean(axis=0)
    columns = [c for c in range(recording.markers) if present[c] >= MIN_PRESENT_FRACTION]
    if not columns:
        raise NoCycles(
            f"no marker is present in {MIN_PRESENT_FRACTION:.0%} of the "
            f"{recording.frames} frames, so none could be chosen to find cycles on"
        )
    traces = {c: _trace(recording, c, axis).smooth_mm for c in columns}
    # One percentile call over every trace (each row's order statistics and their
    # interpolation are those of its own call), not one per marker.
    low, high = np.percentile(np.stack(list(traces.values())), [1.0, 99.0], axis=1)
    ranges = dict(zip(traces, (high - low).tolist(), strict=True))
    widest = max(ranges.values())
    periodic: dict[int, float] = {}
    for column in columns:
        if widest <= 0.0 or ranges[column] < MIN_RANGE_SHARE * widest:
            continue
        period = _period(traces[column], recording.rate_hz, min_period_s, max_period_s)
        if period is not None:
            periodic[column] = period.periodicity
    best = None
    if periodic:
        clearest = max(periodic.values())
        # The widest-moving of the clearly periodic markers: the end of the chain
        # (handle, pedal, glove), whose minima are the sharpest.
        best = max(
            (c for c, p in periodic.items() if p >= CLEAR_SHARE * clearest),
            key=lambda c: (ranges[c], -c),
        )
    if best is None:
        raise NoCycles(
            f"none of the {len(columns)} markers present in {MIN_PRESENT_FRACTION:.0%} of "
            "frames moves periodically (no autocorrelation peak of at least "
            f"{MIN_PERIODICITY} within the allowed periods)"
        )
    return best


def _check_periods(min_period_s: float | None, max_period_s: float | None) -> None:
    for name, value in (("min_period_s", min_period_s), ("max_period_s", max_period_s)):
        if value is not None and not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"{name} must be a positive number of seconds, got {value}")
    if min_period_s is not None and max_period_s is not None and min_period_s >= max_period_s:
        raise ValueError(f"min_period_s ({min_period_s}) must be below max_period_s")


def cycles_from_marker(
    recording: Recording,
    marker: str | None = None,
    axis: Axis = "auto",
    min_period_s: float | None = None,
    max_period_s: float | None = None,
) -> CycleDetection:
    """Cycles between consecutive minima of one marker's projection on an axis.

    ``marker``: a label as stored or its match key (no case, no subject
    prefix). ``None`` chooses: among markers present in at least 90 % of frames
    and moving at least a quarter as much as the most moving one, those whose
    periodicity (autocorrelation at the period) is within 90 % of the best,
    and of these the widest-moving (``detail["marker"]`` names it; pass it to
    the other recording of a comparison so both are cut on the same marker).
    ``axis``: ``"auto"`` is the first principal component of the marker's
    trajectory, oriented so its largest-magnitude lab component is positive;
    ``"x"``, ``"y"``, ``"z"`` a lab axis, ``"-x"``... its opposite (boundaries
    at the maxima along it).

    Method: gaps bridged linearly (for detection only), 2nd-order Butterworth
    low-pass at 6 Hz applied forward and backward (zero lag); the period ``T``
    is the first autocorrelation peak reaching 80 % of the highest within the
    allowed lags; boundaries are ``scipy.signal.find_peaks`` of the negated
    projection, at least ``0.6 T`` apart, with a prominence of at least 25 % of
    the projection's 1st-99th percentile range. Only minima inside the signal
    qualify, so partial cycles at the ends are left out. Boundaries inside a gap
    longer than 0.25 s (or touching an edge) are dropped, and so are cycles
    spanning one. Raises ``NoCycles`` when fewer than 2 boundaries remain.
    """
    from scipy import signal  # on use: scipy.signal costs seconds to import

    _check_periods(min_period_s, max_period_s)
    if recording.frames < 4:
        raise NoCycles(f"the recording has {recording.frames} frames, too few for cycles")
    if marker is None:
        column = _choose_marker(recording, axis, min_period_s, max_period_s)
    else:
        column = _marker_column(recording, marker)
    label = recording.labels[column]
    trace = _trace(recording, column, axis)
    rate = recording.rate_hz
    axis_text = "its main axis" if axis == "auto" else f"axis {axis}"
    # A still marker's detrended trace is rounding noise, whose autocorrelation
    # can look periodic: below a micrometre of motion there is nothing to find.
    still = float(np.ptp(trace.smooth_mm)) < STILL_MM
    period = None if still else _period(trace.smooth_mm, rate, min_period_s, max_period_s)
    if period is None:
        spread = float(np.ptp(trace.smooth_mm))
        raise NoCycles(
            f"marker '{label}' does not move periodically along {axis_text} (range "
            f"{spread:.1f} mm; no autocorrelation peak of at least {MIN_PERIODICITY} "
            "within the allowed periods)"
        )
    low, high = np.percentile(trace.smooth_mm, [1.0, 99.0])
    prominence = PROMINENCE_SHARE * float(high - low)
    distance = max(1, math.floor(DISTANCE_SHARE * period.frames))
    minima, _ = signal.find_peaks(-trace.smooth_mm, distance=distance, prominence=prominence)
    boundaries = [int(m) for m in minima if not trace.untrusted[m]]
    cycles = tuple(
        Cycle(a, b)
        for a, b in itertools.pairwise(boundaries)
        if not trace.untrusted[a : b + 1].any()
    )
    detail = {
        "marker": label,
        "marker_chosen": "given" if marker is not None else "automatic",
        "axis": [float(v) for v in trace.axis],
        "axis_mode": axis,
        "period_frames": period.frames,
        "period_s": period.frames / rate,
        "periodicity": period.periodicity,
        "cutoff_hz": min(CUTOFF_HZ, 0.4 * rate),
        "distance_frames": distance,
        "prominence_mm": prominence,
        "boundaries": len(boundaries),
    }
    if not cycles:
        raise NoCycles(
            f"found {len(boundaries)} minimum of marker '{label}' along {axis_text} "
            f"(period {period.frames / rate:.2f} s, prominence at least {prominence:.1f} mm); "
            "need at least 2 to make a whole cycle"
        )
    return CycleDetection(cycles=cycles, source="marker", detail=detail)


# --- either ----------------------------------------------------------------------------


def detect_cycles(
    recording: Recording,
    mode: Mode,
    *,
    event_label: str = "Foot Strike",
    event_context: str | None = None,
    marker: str | None = None,
    axis: Axis = "auto",
    min_period_s: float | None = None,
    max_period_s: float | None = None,
) -> CycleDetection:
    """Cycles from events, from a marker, or (``"auto"``) from events when they make
    at least one cycle and from the marker otherwise."""
    if mode == "events":
        return cycles_from_events(recording, event_label, event_context)
    if mode == "marker":
        return cycles_from_marker(recording, marker, axis, min_period_s, max_period_s)
    try:
        found = cycles_from_events(recording, event_label, event_context)
        return found
    except NoCycles as error:
        from_events = error.message
    try:
        return cycles_from_marker(recording, marker, axis, min_period_s, max_period_s)
    except NoCycles as error:
        raise NoCycles(f"events: {from_events}; marker: {error.message}") from error


# --- time normalisation ----------------------------------------------------------------


def normalise_cycles(
    positions: np.ndarray, cycles: Sequence[Cycle], points: int = 101
) -> np.ndarray:
    """Each cycle linearly resampled to ``points`` equally spaced instants.

    ``positions``: ``(frames, markers, 3)``. Returns ``(len(cycles), points,
    markers, 3)``. Point ``j`` of cycle ``c`` lies at fractional frame
    ``t_j = start + j (end - start) / (points - 1)``, so 0 % is ``start`` and
    100 % is ``end``, and is ``(1 - f) p[i] + f p[i + 1]`` with ``i = floor(t_j)``,
    ``f = t_j - i``. It is NaN when either bracketing sample is NaN; an instant
    falling exactly on a frame takes that frame's sample alone.
    """
    if points < 2:
        raise ValueError(f"points must be at least 2, got {points}")
    frames = positions.shape[0]
    out = np.empty((len(cycles), points, *positions.shape[1:]), dtype=np.float64)
    for k, cycle in enumerate(cycles):
        if not 0 <= cycle.start < cycle.end < frames:
            raise ValueError(f"cycle {cycle} does not lie within frames 0..{frames - 1}")
        t = np.linspace(cycle.start, cycle.end, points)
        below = np.minimum(np.floor(t).astype(np.intp), cycle.end - 1)
        frac = (t - below)[:, None, None]
        before, after = positions[below], positions[below + 1]
        blended = (1.0 - frac) * before + frac * after
        # On an exact frame, NaN * 0 from the unused neighbour must not leak in.
        out[k] = np.where(frac == 0.0, before, np.where(frac == 1.0, after, blended))
    return out
