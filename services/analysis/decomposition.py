"""What kind of difference each marker shows: offset, gain, timing, and the shape left over.

With cycles the inputs are the two recordings' time-normalised cycles,
``reference`` ``(reference cycles, points, markers, 3)`` and ``candidate``
``(candidate cycles, points, markers, 3)``, mm, NaN where missing. For marker m
the reference's mean cycle r(t) and the candidate's c(t), ``(points, 3)``, are
the means over the cycles present at each point, at the points ``0..P-1`` (0 %
to 100 %). The last point is the next cycle's first, so the means and SDs over
the cycle (``mean_t``, ``sd_t``) run over the P - 1 points of one period,
``0..P-2``. Per axis a:

1. ``offset_mm[a] = mean_t c_a(t) - mean_t r_a(t)`` (candidate minus reference).
2. ``gain[a] = sd_t c_a(t) / sd_t r_a(t)`` (population SDs over the cycle of the
   mean cycles: the ratio of the movements' amplitudes; None when the
   reference does not move along a).
3. ``timing`` (% of the cycle, one for the three axes): the shift tau that
   best aligns the two mean cycles, positive when the candidate is later, i.e.
   c(t) ~ r(t - tau). Each mean cycle is first made periodic by subtracting its
   within-cycle drift, the straight line from its value at 0 % to its value at
   100 % (a treadmill walker drifts); each candidate axis is then centred and
   scaled to the reference's SD (so offset and gain do not move tau). tau
   maximises the circular cross-correlation summed over the axes,
   ``sum_a sum_t r~_a(t) c~_a(t + tau)``, over the P - 1 distinct points (the
   last repeats the first), to a fraction of a point by a parabola through the
   best point and its two neighbours; |tau| <= 50 %.
4. ``shape_rmse_mm``: what is left after removing, in this order, the timing
   (the candidate's periodic part shifted back by tau, by linear interpolation,
   its drift line kept), the offset (each axis of both centred on its mean)
   and the gain (each centred candidate axis divided by its gain):
   ``sqrt(mean_t,a (c''_a(t) - r'_a(t))^2)`` over the P points and the axes the
   reference moves along. Mean and SD over a whole period do not change under
   a circular shift, so this order only fixes how each step is applied, not
   the estimates.

Without cycles (``decompose_recordings``), the inputs are the two whole
recordings ``(frames, markers, 3)`` at one rate: offset and gain are the same
formulas over all present frames, ``timing_s`` is the lag of best pooled r of
that marker (``timing.find_lag``, positive when the candidate starts later),
and the shape residual is taken over the overlap at that lag, each recording
centred on its own mean over all its present frames and the candidate divided by
its gain.

Pooled over the markers with figures: the mean of the signed offsets per axis
and of the timings, the mean gain per axis, and the RMS of the shape residuals
``sqrt(mean_m shape_rmse_mm_m^2)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from services.analysis import timing as time_alignment
from services.indicators.errors import NoOverlappingSamples

# A mean cycle whose SD over the cycle is below this (mm) on an axis does not move along it.
STILL_MM: Final = 1e-6


@dataclass(frozen=True, slots=True)
class MarkerDifference:
    """One marker's decomposition (see the module docstring for each formula).

    ``timing`` is in % of the cycle with cycles, in seconds without (``timing_unit``);
    ``reason`` says why the figures are None (the marker missing throughout one recording).
    """

    label: str
    offset_mm: tuple[float, float, float] | None
    gain: tuple[float | None, float | None, float | None] | None
    timing: float | None
    shape_rmse_mm: float | None
    reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        found: dict[str, Any] = {
            "label": self.label,
            "offset_mm": None if self.offset_mm is None else list(self.offset_mm),
            "gain": None if self.gain is None else list(self.gain),
            "timing": self.timing,
            "shape_rmse_mm": self.shape_rmse_mm,
        }
        if self.reason is not None:
            found["reason"] = self.reason
        return found


@dataclass(frozen=True, slots=True)
class Decomposition:
    """Every marker's decomposition and the pooled figures; ``timing_unit`` is
    ``"pct_cycle"`` with cycles and ``"s"`` without."""

    timing_unit: str
    markers: tuple[MarkerDifference, ...]
    offset_mm: tuple[float, float, float] | None
    gain: tuple[float | None, float | None, float | None] | None
    timing: float | None
    shape_rmse_mm: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "timing_unit": self.timing_unit,
            "pooled": {
                "offset_mm": None if self.offset_mm is None else list(self.offset_mm),
                "gain": None if self.gain is None else list(self.gain),
                "timing": self.timing,
                "shape_rmse_mm": self.shape_rmse_mm,
            },
            "per_marker": [m.to_dict() for m in self.markers],
        }


def _nanmean(stack: np.ndarray) -> np.ndarray:
    """The mean over axis 0 of the present values; NaN where none is present."""
    present = np.isfinite(stack)
    count = present.sum(axis=0)
    total = np.where(present, stack, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean: np.ndarray = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    return mean


def _gains(reference_sd: np.ndarray, candidate_sd: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore", divide="ignore"):
        gain: np.ndarray = np.where(reference_sd > STILL_MM, candidate_sd / reference_sd, np.nan)
    return gain


def _drift(curve: np.ndarray) -> np.ndarray:
    """The straight line from the curve's first point to its last, ``(points, 3)``."""
    s = np.linspace(0.0, 1.0, curve.shape[0])[:, None]
    line: np.ndarray = curve[0] + s * (curve[-1] - curve[0])
    return line


def _best_shift(reference: np.ndarray, candidate: np.ndarray) -> float:
    """tau in points (see step 3): ``candidate(t + tau) ~ reference(t)`` on periodic curves
    ``(n, 3)`` of the n distinct points of one period, centred and scaled."""
    n = reference.shape[0]
    spectrum = np.conj(np.fft.rfft(reference, axis=0)) * np.fft.rfft(candidate, axis=0)
    # correlation[k] = sum_t r(t) c(t + k): the candidate k points later matches.
    correlation = np.fft.irfft(spectrum, n=n, axis=0).sum(axis=1)
    best = int(np.argmax(correlation))
    left, mid, right = correlation[(best - 1) % n], correlation[best], correlation[(best + 1) % n]
    curvature = left - 2.0 * mid + right
    fraction = 0.5 * (left - right) / curvature if curvature < 0.0 else 0.0
    shift = best + float(np.clip(fraction, -0.5, 0.5))
    # Circular: a shift past half the period is the same as one the other way.
    return shift - n if shift > n / 2 else shift


def _shifted(periodic: np.ndarray, shift: float) -> np.ndarray:
    """``periodic(t + shift)`` at t = 0..n (the n+1 points, last = first), by linear
    interpolation on the periodic extension of the n distinct points ``(n, 3)``."""
    n = periodic.shape[0]
    t = (np.arange(n + 1) + shift) % n
    below = np.floor(t).astype(np.intp)
    frac = (t - below)[:, None]
    out: np.ndarray = (1.0 - frac) * periodic[below % n] + frac * periodic[(below + 1) % n]
    return out


def _cycle_marker(label: str, r: np.ndarray, c: np.ndarray) -> MarkerDifference:
    """Steps 1-4 for one marker, from each recording's mean cycle ``(points, 3)``."""
    if not (np.isfinite(r).all() and np.isfinite(c).all()):
        return MarkerDifference(
            label, None, None, None, None, "missing at some point of every cycle of a recording"
        )
    points = r.shape[0]
    # Over one period: the last point is the next cycle's first.
    offset = c[:-1].mean(axis=0) - r[:-1].mean(axis=0)
    r_sd, c_sd = r[:-1].std(axis=0), c[:-1].std(axis=0)
    gain = _gains(r_sd, c_sd)
    moving = np.isfinite(gain) & (c_sd > STILL_MM)
    if not moving.any():
        return MarkerDifference(label, _float3(offset), _gain3(gain), None, None)
    # Periodic parts of the n = points - 1 distinct points, centred (and the
    # candidate scaled by its gain) on the axes both move along.
    r_drift, c_drift = _drift(r), _drift(c)
    r_periodic = (r - r_drift)[:-1]
    c_periodic = (c - c_drift)[:-1]
    r_centred = r_periodic - r_periodic.mean(axis=0)
    c_centred = (c_periodic - c_periodic.mean(axis=0)) / np.where(moving, gain, 1.0)
    shift = _best_shift(r_centred[:, moving], c_centred[:, moving])
    n = points - 1
    timing_pct = 100.0 * shift / n
    # Timing removed: the candidate's periodic part moved back by tau, its drift kept.
    c_aligned = _shifted(c_periodic, shift) + c_drift
    r_level = r - r.mean(axis=0)
    c_level = (c_aligned - c_aligned.mean(axis=0)) / np.where(moving, gain, 1.0)
    residual = (c_level - r_level)[:, moving]
    shape = float(np.sqrt(np.mean(residual**2)))
    return MarkerDifference(label, _float3(offset), _gain3(gain), timing_pct, shape)


def _float3(values: np.ndarray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def _gain3(values: np.ndarray) -> tuple[float | None, float | None, float | None]:
    a, b, c = (float(v) if math.isfinite(v) else None for v in values)
    return (a, b, c)


def _check(reference: np.ndarray, candidate: np.ndarray, labels: Sequence[str], ndim: int) -> None:
    for name, stack in (("reference", reference), ("candidate", candidate)):
        if stack.ndim != ndim or stack.shape[-1] != 3:
            raise ValueError(f"{name} has shape {stack.shape}; expected {ndim} dimensions, last 3")
    if reference.shape[-2] != candidate.shape[-2] or len(labels) != reference.shape[-2]:
        raise ValueError(
            f"{len(labels)} labels for {reference.shape[-2]} reference and "
            f"{candidate.shape[-2]} candidate markers"
        )


def decompose_cycles(
    reference: np.ndarray, candidate: np.ndarray, labels: Sequence[str]
) -> Decomposition:
    """Each marker's offset, gain, timing (% of the cycle) and shape residual, and the pooled
    figures, from the two recordings' time-normalised cycles (module docstring)."""
    ref = np.asarray(reference, dtype=np.float64)
    cand = np.asarray(candidate, dtype=np.float64)
    _check(ref, cand, labels, 4)
    if ref.shape[1] != cand.shape[1] or ref.shape[1] < 3:
        raise ValueError(
            f"both need the same number of points per cycle, at least 3 "
            f"(got {ref.shape[1]} and {cand.shape[1]})"
        )
    # Every marker's mean cycle at once, (points, markers, 3): the mean over the cycles
    # axis adds the cycles in order whatever the other axes, so each marker's is the one
    # its own stack would give; a C-ordered copy per marker keeps the layout it had.
    r_mean, c_mean = _nanmean(ref), _nanmean(cand)
    markers = tuple(
        _cycle_marker(
            str(label),
            np.ascontiguousarray(r_mean[:, m]),
            np.ascontiguousarray(c_mean[:, m]),
        )
        for m, label in enumerate(labels)
    )
    return _pooled("pct_cycle", markers)


def decompose_recordings(
    reference: np.ndarray,
    candidate: np.ndarray,
    labels: Sequence[str],
    rate_hz: float,
    max_lag: int | None = None,
) -> Decomposition:
    """The same without cycles: whole recordings ``(frames, markers, 3)`` at ``rate_hz``;
    timing in seconds from ``timing.find_lag`` per marker (``max_lag`` frames, default
    half the shorter recording)."""
    ref = np.asarray(reference, dtype=np.float64)
    cand = np.asarray(candidate, dtype=np.float64)
    _check(ref, cand, labels, 3)
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz}")
    found = []
    for m, label in enumerate(labels):
        found.append(
            _recording_marker(str(label), ref[:, m : m + 1], cand[:, m : m + 1], rate_hz, max_lag)
        )
    return _pooled("s", tuple(found))


def _recording_marker(
    label: str, ref: np.ndarray, cand: np.ndarray, rate_hz: float, max_lag: int | None
) -> MarkerDifference:
    r_present = np.isfinite(ref[:, 0]).all(axis=1)
    c_present = np.isfinite(cand[:, 0]).all(axis=1)
    if r_present.sum() < 2 or c_present.sum() < 2:
        return MarkerDifference(label, None, None, None, None, "missing in almost every frame")
    r_mean, c_mean = ref[r_present, 0].mean(axis=0), cand[c_present, 0].mean(axis=0)
    gain = _gains(ref[r_present, 0].std(axis=0), cand[c_present, 0].std(axis=0))
    offset = c_mean - r_mean
    moving = np.isfinite(gain) & (gain > 0.0)
    try:
        lag = time_alignment.find_lag(ref, cand, max_lag)
    except NoOverlappingSamples as exc:
        # This marker alone: present in both, but never at once within the lags searched.
        return MarkerDifference(label, _float3(offset), _gain3(gain), None, None, exc.message)
    if not moving.any() or not math.isfinite(lag.pearson):
        return MarkerDifference(label, _float3(offset), _gain3(gain), None, None)
    r_part, c_part = time_alignment.overlap(ref, cand, lag.lag_frames)
    both = np.isfinite(r_part[:, 0]).all(axis=1) & np.isfinite(c_part[:, 0]).all(axis=1)
    residual = (
        (c_part[both, 0] - c_mean) / np.where(moving, gain, 1.0) - (r_part[both, 0] - r_mean)
    )[:, moving]
    shape = float(np.sqrt(np.mean(residual**2))) if residual.size else None
    return MarkerDifference(label, _float3(offset), _gain3(gain), lag.lag_frames / rate_hz, shape)


def _pooled(unit: str, markers: tuple[MarkerDifference, ...]) -> Decomposition:
    offsets = np.array([m.offset_mm for m in markers if m.offset_mm is not None], dtype=float)
    gains = np.array(
        [[np.nan if g is None else g for g in m.gain] for m in markers if m.gain is not None],
        dtype=float,
    ).reshape(-1, 3)
    timings = np.array([m.timing for m in markers if m.timing is not None], dtype=float)
    shapes = np.array(
        [m.shape_rmse_mm for m in markers if m.shape_rmse_mm is not None], dtype=float
    )
    mean_gain = np.full(3, np.nan)
    for a in range(3):
        defined = gains[np.isfinite(gains[:, a]), a]
        if defined.size:
            mean_gain[a] = defined.mean()
    return Decomposition(
        timing_unit=unit,
        markers=markers,
        offset_mm=_float3(offsets.mean(axis=0)) if len(offsets) else None,
        gain=_gain3(mean_gain) if len(gains) else None,
        timing=float(timings.mean()) if timings.size else None,
        shape_rmse_mm=float(np.sqrt(np.mean(shapes**2))) if shapes.size else None,
    )
