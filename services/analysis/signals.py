"""Signal preprocessing of marker trajectories: resampling, gap filling, low-pass filtering.

Every function takes ``positions`` of shape ``(frames, markers, 3)``, float64,
millimetres, NaN for a missing sample (its three axes NaN together), never
modifies it, and returns new arrays. A sample counts as present only when all
three of its coordinates are finite.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np

# Finite samples taken on each side of a gap for the cubic spline: enough for
# the spline to follow the local curvature, few enough that distant motion
# (another stride, say) does not bend the fill.
CUBIC_SUPPORT = 10

# A resampling instant closer than this (in input frames) to an input frame is
# that frame: rate ratios such as 120/100 are not exact in binary.
_EXACT_HIT = 1e-9


def _check_positions(positions: np.ndarray) -> np.ndarray:
    array = np.asarray(positions, dtype=np.float64)
    if array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"positions must have shape (frames, markers, 3), not {array.shape}")
    return array


def _check_rate(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number of Hz, not {value!r}")
    return float(value)


def _present(positions: np.ndarray) -> np.ndarray:
    """``(frames, markers)`` bool: all three coordinates finite."""
    result: np.ndarray = np.isfinite(positions).all(axis=2)
    return result


def _runs(present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and stop (exclusive) indices of the runs of True in a 1-D bool array."""
    edges = np.diff(np.concatenate(([False], present, [False])).astype(np.int8))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def resample(positions: np.ndarray, from_hz: float, to_hz: float) -> np.ndarray:
    """Resample ``positions`` from ``from_hz`` to ``to_hz`` by linear interpolation in time.

    Input frame f is at time f / from_hz, output sample k at k / to_hz (frame 0
    at t = 0 in both), for every k with k / to_hz <= (frames - 1) / from_hz, so
    the output never extrapolates. With u = k from_hz / to_hz (in input frames),
    i = floor(u) and a = u - i, the output is (1 - a) x[i] + a x[i + 1]; it is
    NaN when either of the two is missing. An exact hit (a = 0, within 1e-9
    frames) copies frame i alone, so a missing neighbour does not matter.

    Returns ``(K, markers, 3)``; ``(0, markers, 3)`` for an empty input. Raises
    ``ValueError`` on a non-positive or non-finite rate.
    """
    x = _check_positions(positions)
    from_hz = _check_rate("from_hz", from_hz)
    to_hz = _check_rate("to_hz", to_hz)
    frames = x.shape[0]
    if frames == 0:
        return np.empty_like(x)
    span = (frames - 1) * to_hz  # k is kept while k * from_hz <= span
    last = math.floor(span / from_hz)
    # The quotient may round across an integer; settle k on the products.
    while (last + 1) * from_hz <= span:
        last += 1
    while last > 0 and last * from_hz > span:
        last -= 1
    k = np.arange(last + 1, dtype=np.float64)
    # (k * from_hz) / to_hz, not k * (from_hz / to_hz): the former is exact
    # whenever the true value is an integer and the rates are.
    u = (k * from_hz) / to_hz
    nearest = np.rint(u)
    hit = np.abs(u - nearest) <= _EXACT_HIT
    u = np.where(hit, nearest, u)
    i0 = np.minimum(np.floor(u).astype(np.intp), frames - 1)
    i1 = np.minimum(i0 + 1, frames - 1)
    a = (u - i0)[:, None, None]
    blend = (1.0 - a) * x[i0] + a * x[i1]
    result: np.ndarray = np.where(hit[:, None, None], x[i0], blend)
    return result


@dataclass(frozen=True, slots=True)
class GapFillReport:
    """What ``fill_gaps`` did.

    ``samples_filled``: (frame, marker) samples filled; ``gaps_filled``: gaps
    filled; ``gaps_left``: gaps left missing (longer than ``max_frames``, or
    touching the first or last frame); ``per_marker_filled``: samples filled per
    marker, in column order.
    """

    max_frames: int
    method: str
    samples_filled: int
    gaps_filled: int
    gaps_left: int
    per_marker_filled: tuple[int, ...]

    def to_dict(self) -> dict[str, Any]:
        found = asdict(self)
        found["per_marker_filled"] = list(self.per_marker_filled)
        return found


def fill_gaps(
    positions: np.ndarray, max_frames: int, method: Literal["linear", "cubic"]
) -> tuple[np.ndarray, GapFillReport]:
    """Fill the interior gaps of at most ``max_frames`` missing frames of each marker.

    A gap is a maximal run of missing samples of one marker; it is interior
    when the marker is present just before and just after it. Only interior
    gaps of length <= ``max_frames`` are filled, each axis separately:

    * ``linear``: the straight line between the two bounding samples,
      x(f) = x(a) + (f - a) (x(b) - x(a)) / (b - a);
    * ``cubic``: a not-a-knot ``scipy.interpolate.CubicSpline`` in frame index
      through the ``CUBIC_SUPPORT`` (10) nearest present samples on each side of
      the gap (fewer where the recording has fewer), taken from the input, so
      fills never feed each other. Not-a-knot (rather than natural) reproduces
      any cubic polynomial exactly; it and the linear fill reproduce a straight
      line exactly.

    Returns the filled copy and a ``GapFillReport``. Raises ``ValueError`` on a
    negative ``max_frames`` or an unknown ``method``.
    """
    x = _check_positions(positions)
    if max_frames < 0:
        raise ValueError(f"max_frames must be >= 0, not {max_frames}")
    if method not in ("linear", "cubic"):
        raise ValueError(f"method must be 'linear' or 'cubic', not {method!r}")
    frames, markers, _ = x.shape
    out = x.copy()
    present = _present(x)
    per_marker = [0] * markers
    gaps_filled = gaps_left = 0
    for m in range(markers):
        starts, stops = _runs(~present[:, m])
        if starts.size == 0:
            continue
        interior = (starts > 0) & (stops < frames)
        fill = interior & (stops - starts <= max_frames)
        gaps_left += int((~fill).sum())
        if not fill.any():
            continue
        known = np.flatnonzero(present[:, m])
        for start, stop in zip(starts[fill], stops[fill], strict=True):
            targets = np.arange(start, stop)
            if method == "linear":
                before, after = start - 1, stop
                t = ((targets - before) / (after - before))[:, None]
                out[start:stop, m] = (1.0 - t) * x[before, m] + t * x[after, m]
            else:
                # Present samples before the gap end at position `cut` in `known`.
                cut = int(np.searchsorted(known, start))
                support = known[max(0, cut - CUBIC_SUPPORT) : cut + CUBIC_SUPPORT]
                from scipy.interpolate import CubicSpline  # on use: a slow import

                spline = CubicSpline(support, x[support, m], axis=0, bc_type="not-a-knot")
                out[start:stop, m] = spline(targets)
            per_marker[m] += int(stop - start)
            gaps_filled += 1
    report = GapFillReport(
        max_frames=int(max_frames),
        method=method,
        samples_filled=sum(per_marker),
        gaps_filled=gaps_filled,
        gaps_left=gaps_left,
        per_marker_filled=tuple(per_marker),
    )
    return out, report


@dataclass(frozen=True, slots=True)
class LowpassReport:
    """What ``lowpass`` did.

    ``cutoff_hz``: where the zero-lag filter's gain is 1/sqrt(2) (-3 dB);
    ``design_cutoff_hz``: the cutoff handed to ``scipy.signal.butter`` to put it
    there; ``order``: the Butterworth order of one pass (the forward-backward
    filter has twice that); ``runs_filtered`` / ``runs_left``: contiguous runs of
    present frames of a marker filtered / left as they were (too short for the
    filter's edge padding); ``samples_left``: (frame, marker) samples in those.
    """

    cutoff_hz: float
    order: int
    runs_filtered: int
    runs_left: int
    samples_left: int
    design_cutoff_hz: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def design_cutoff_hz(rate_hz: float, cutoff_hz: float, order: int) -> float:
    """The one-pass Butterworth cutoff that puts the forward-backward -3 dB point at ``cutoff_hz``.

    A digital Butterworth filter of order n and cutoff f' (bilinear transform,
    as ``scipy.signal.butter`` designs it) has |H(f)|² = 1 / (1 + (tan(π f / fs)
    / tan(π f' / fs))^(2n)). Filtering forward then backward squares it, so the
    zero-lag gain at f' itself is 1/2 (-6 dB). Asking |H(f_c)|² = 1/sqrt(2)
    gives tan(π f' / fs) = tan(π f_c / fs) / (sqrt(2) - 1)^(1 / (2n)): the
    correction of Winter (2009, §3.4) made exact for the digital filter.
    """
    warp = (math.sqrt(2.0) - 1.0) ** (1.0 / (2.0 * order))
    return rate_hz / math.pi * math.atan(math.tan(math.pi * cutoff_hz / rate_hz) / warp)


def _min_run(sos: np.ndarray) -> int:
    # sosfiltfilt's default odd extension needs more samples than its padding
    # length: 3 (2 sections + 1 - trailing zero coefficients), as scipy computes it.
    ntaps = 2 * int(sos.shape[0]) + 1
    ntaps -= min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    return 3 * ntaps + 1


def lowpass(
    positions: np.ndarray, rate_hz: float, cutoff_hz: float, order: int = 4
) -> tuple[np.ndarray, LowpassReport]:
    """Zero-lag Butterworth low-pass of every marker trajectory, run by run.

    ``scipy.signal.butter(order, f', fs=rate_hz, output="sos")`` applied with
    ``sosfiltfilt`` (forward, then backward: no phase shift, twice the order,
    the magnitude response squared). ``f'`` is ``design_cutoff_hz``, chosen so
    that the gain of the whole zero-lag filter is 1/sqrt(2) (-3 dB) at
    ``cutoff_hz``: |H(f)|⁴ of the one-pass filter. Each contiguous run of present
    frames of each marker is filtered on its own (gaps stay NaN and are never
    bridged); a run not longer than the filter's edge padding (3 (2 ⌈order/2⌉ +
    1) frames, 15 at order 4) is returned unfiltered and counted.

    Raises ``ValueError`` when ``cutoff_hz`` is not in (0, rate_hz / 2) or
    ``order`` < 1.
    """
    x = _check_positions(positions)
    rate_hz = _check_rate("rate_hz", rate_hz)
    if not (math.isfinite(cutoff_hz) and 0 < cutoff_hz < rate_hz / 2):
        raise ValueError(
            f"cutoff_hz must lie strictly between 0 and the Nyquist frequency "
            f"rate_hz / 2 = {rate_hz / 2:g} Hz, not {cutoff_hz!r}"
        )
    if order < 1:
        raise ValueError(f"order must be >= 1, not {order}")
    design = design_cutoff_hz(rate_hz, cutoff_hz, order)
    # On use: scipy.signal costs seconds to import, and most comparisons never filter.
    from scipy.signal import butter, sosfiltfilt

    sos = butter(order, design, btype="low", fs=rate_hz, output="sos")
    shortest = _min_run(sos)
    out = x.copy()
    present = _present(x)
    # Markers seen over the same frames are filtered in one call.
    spans: defaultdict[tuple[int, int], list[int]] = defaultdict(list)
    runs_left = samples_left = 0
    for m in range(x.shape[1]):
        for start, stop in zip(*_runs(present[:, m]), strict=True):
            if stop - start < shortest:
                runs_left += 1
                samples_left += int(stop - start)
            else:
                spans[(int(start), int(stop))].append(m)
    for (start, stop), columns in spans.items():
        out[start:stop, columns] = sosfiltfilt(sos, x[start:stop, columns], axis=0)
    report = LowpassReport(
        cutoff_hz=float(cutoff_hz),
        order=int(order),
        runs_filtered=sum(len(c) for c in spans.values()),
        runs_left=runs_left,
        samples_left=samples_left,
        design_cutoff_hz=design,
    )
    return out, report
