"""The sums every indicator is made of, in one compiled two-pass loop.

For each matched marker ``j`` and axis ``a``, over the frames ``f < n`` where all
three coordinates of the marker are finite in both recordings (N_j such frames):

* pass 1: ``N_j``, ``S_x = Σ x``, ``S_y = Σ y`` and ``E = Σ (x - y)²``;
* pass 2, around the means ``m_x = S_x / N_j``, ``m_y = S_y / N_j``:
  ``C_xy = Σ (x - m_x)(y - m_y)``, ``C_xx = Σ (x - m_x)²``, ``C_yy = Σ (y - m_y)²``.

Beside them, for the fuller indicators (``services.analysis.measures``):
``A = Σ |x - y|``, the reference's range ``max x - min x``, and the same sums
per cycle when the n frames are G cycles of n / G frames each (centred on each
cycle's own means). One kernel for every indicator: the paper's numbers and
the fuller ones are read from the same sums of the same samples.

Two passes, not ``Σxy - N m_x m_y``: that one-pass form loses every digit to
cancellation on a marker that barely moves far from the origin.

The loops read the full ``(frames, markers, 3)`` arrays through the matched
column indices; a fancy-indexed copy of the two sub-arrays alone would cost as
much as the whole computation. Float64 throughout, no fastmath (which would let
the compiler reorder the sums), sums taken in frame order as a plain loop would.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

# Below this multiple of a constant series' rounding bound (see _flat_floor) a
# centred sum is checked exactly; above it the series certainly moves.
_FLOOR_MARGIN = 4.0


@dataclass(frozen=True, slots=True, eq=False)
class MarkerSums:
    """The sums of the matched markers that every indicator needs, in mm and mm².

    ``counts``: ``(matched,)`` int64, N_j. ``sums_mm2``: ``(4, matched, 3)``, the
    (marker, axis) sums E, C_xy, C_xx, C_yy stacked in that order, so that every
    level of the breakdown can be summed from them in one call. ``abs_diff_mm``:
    ``(matched, 3)`` A = Σ |x - y|; ``rom_mm``: the reference's max - min over the
    counted frames (0 where none counts); ``means_mm``: ``(matched, 6)`` m_x (3
    axes) then m_y (0 where none counts).

    Per cycle (the frames cut into ``cycles`` equal runs, in order): ``cycle_counts``
    ``(G, matched)`` F_g; ``cycle_sums_mm2`` ``(5, G, matched, 3)``: E_g, A_g and the
    sums C_xy,g, C_xx,g, C_yy,g centred on the cycle's own means; ``cycle_means_mm``
    ``(G, matched, 6)``. With one cycle these are the whole-run sums.
    """

    counts: np.ndarray  # (matched,) N_j
    sums_mm2: np.ndarray  # (4, matched, 3): E, C_xy, C_xx, C_yy
    abs_diff_mm: np.ndarray  # (matched, 3): A
    rom_mm: np.ndarray  # (matched, 3)
    means_mm: np.ndarray  # (matched, 6)
    cycle_counts: np.ndarray  # (G, matched)
    cycle_sums_mm2: np.ndarray  # (5, G, matched, 3): E_g, A_g, C_xy,g, C_xx,g, C_yy,g
    cycle_means_mm: np.ndarray  # (G, matched, 6)


def _all_finite(x0: float, x1: float, x2: float, y0: float, y1: float, y2: float) -> bool:
    # A finite sum proves all six terms finite (NaN and inf propagate). Only
    # when it is not does the exact per-term test decide, so that six huge but
    # finite coordinates whose sum overflows still count. The common, valid
    # sample costs 7 operations instead of 12.
    s = x0 + x1 + x2 + y0 + y1 + y2
    if s - s == 0.0:
        return True
    return (x0 - x0) + (x1 - x1) + (x2 - x2) + (y0 - y0) + (y1 - y1) + (y2 - y2) == 0.0


_all_finite_jit: Callable[..., bool] = njit(inline="always")(_all_finite)


def _flat_floor(count: int, mean: float) -> float:
    # A constant series c summed in order has |m - c| <= eps |c| (N + 3) / 4, so
    # its centred sum of squares is at most N (eps |m| (N + 3) / 4)² (1 + N eps):
    # not exactly 0, though the series never moves. Anything at or below a
    # generous multiple of that bound is checked value by value.
    bound = (count + 3.0) * 2.220446049250313e-16 * abs(mean)
    return _FLOOR_MARGIN * count * bound * bound


_flat_floor_jit: Callable[..., float] = njit(inline="always")(_flat_floor)


def _never_moves(
    positions_mm: np.ndarray,
    column: int,
    axis: int,
    counted: np.ndarray,
    j: int,
    start: int,
    stop: int,
) -> bool:
    first = np.nan
    for f in range(start, stop):
        if counted[f, j]:
            value = positions_mm[f, column, axis]
            if first != first:
                first = value
            elif value != first:
                return False
    return True


_never_moves_jit: Callable[..., bool] = njit(inline="always")(_never_moves)


def _two_pass_sums(
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    x_columns: np.ndarray,
    y_columns: np.ndarray,
    frames: int,
    cycles: int,
) -> tuple[np.ndarray, ...]:
    """Compiled body of ``marker_sums``: the arrays of ``MarkerSums``, in its field order."""
    m = x_columns.shape[0]
    g_count = max(cycles, 1)
    per = frames // g_count  # frames per cycle
    split = g_count > 1
    counts = np.zeros(m, np.int64)
    # Pass 2 reads pass 1's verdict (150 kB at 3000 x 50) instead of testing
    # six values again, and branches on it: measured faster than a branch-free
    # select even with scattered gaps, and real gaps come in runs.
    counted = np.empty((frames, m), np.bool_)
    # Accumulators side by side per marker, [S_x | S_y | E] then [C_xy | C_xx | C_yy]
    # (three axes each): one marker's nine sums share a cache line or two.
    raw = np.zeros((m, 9))
    # [A | max x | min x]: beside the paper's sums, never mixed into them.
    extra = np.zeros((m, 9))
    for j in range(m):
        for a in range(3):
            extra[j, 3 + a] = -np.inf
            extra[j, 6 + a] = np.inf
    cycle_counts = np.zeros((g_count, m), np.int64)
    # Per cycle [S_x | S_y | E | A], filled only when there is more than one cycle.
    cycle_raw = np.zeros((g_count if split else 1, m, 12))
    for f in range(frames):
        g = f // per if split else 0
        for j in range(m):
            cx = x_columns[j]
            cy = y_columns[j]
            x0 = x_mm[f, cx, 0]
            x1 = x_mm[f, cx, 1]
            x2 = x_mm[f, cx, 2]
            y0 = y_mm[f, cy, 0]
            y1 = y_mm[f, cy, 1]
            y2 = y_mm[f, cy, 2]
            ok = _all_finite_jit(x0, x1, x2, y0, y1, y2)
            counted[f, j] = ok
            if ok:
                counts[j] += 1
                raw[j, 0] += x0
                raw[j, 1] += x1
                raw[j, 2] += x2
                raw[j, 3] += y0
                raw[j, 4] += y1
                raw[j, 5] += y2
                d0 = x0 - y0
                d1 = x1 - y1
                d2 = x2 - y2
                raw[j, 6] += d0 * d0
                raw[j, 7] += d1 * d1
                raw[j, 8] += d2 * d2
                extra[j, 0] += abs(d0)
                extra[j, 1] += abs(d1)
                extra[j, 2] += abs(d2)
                extra[j, 3] = max(extra[j, 3], x0)
                extra[j, 4] = max(extra[j, 4], x1)
                extra[j, 5] = max(extra[j, 5], x2)
                extra[j, 6] = min(extra[j, 6], x0)
                extra[j, 7] = min(extra[j, 7], x1)
                extra[j, 8] = min(extra[j, 8], x2)
                if split:
                    cycle_counts[g, j] += 1
                    cycle_raw[g, j, 0] += x0
                    cycle_raw[g, j, 1] += x1
                    cycle_raw[g, j, 2] += x2
                    cycle_raw[g, j, 3] += y0
                    cycle_raw[g, j, 4] += y1
                    cycle_raw[g, j, 5] += y2
                    cycle_raw[g, j, 6] += d0 * d0
                    cycle_raw[g, j, 7] += d1 * d1
                    cycle_raw[g, j, 8] += d2 * d2
                    cycle_raw[g, j, 9] += abs(d0)
                    cycle_raw[g, j, 10] += abs(d1)
                    cycle_raw[g, j, 11] += abs(d2)

    mean = np.zeros((m, 6))
    for j in range(m):
        if counts[j] > 0:
            for k in range(6):
                mean[j, k] = raw[j, k] / counts[j]
    cycle_mean = np.zeros((g_count, m, 6))
    if split:
        for g in range(g_count):
            for j in range(m):
                if cycle_counts[g, j] > 0:
                    for k in range(6):
                        cycle_mean[g, j, k] = cycle_raw[g, j, k] / cycle_counts[g, j]

    centred = np.zeros((m, 9))
    cycle_centred = np.zeros((g_count if split else 1, m, 9))
    for f in range(frames):
        g = f // per if split else 0
        for j in range(m):
            if counted[f, j]:
                cx = x_columns[j]
                cy = y_columns[j]
                p0 = x_mm[f, cx, 0] - mean[j, 0]
                p1 = x_mm[f, cx, 1] - mean[j, 1]
                p2 = x_mm[f, cx, 2] - mean[j, 2]
                q0 = y_mm[f, cy, 0] - mean[j, 3]
                q1 = y_mm[f, cy, 1] - mean[j, 4]
                q2 = y_mm[f, cy, 2] - mean[j, 5]
                centred[j, 0] += p0 * q0
                centred[j, 1] += p1 * q1
                centred[j, 2] += p2 * q2
                centred[j, 3] += p0 * p0
                centred[j, 4] += p1 * p1
                centred[j, 5] += p2 * p2
                centred[j, 6] += q0 * q0
                centred[j, 7] += q1 * q1
                centred[j, 8] += q2 * q2
                if split:
                    for a in range(3):
                        p = x_mm[f, cx, a] - cycle_mean[g, j, a]
                        q = y_mm[f, cy, a] - cycle_mean[g, j, 3 + a]
                        cycle_centred[g, j, a] += p * q
                        cycle_centred[g, j, 3 + a] += p * p
                        cycle_centred[g, j, 6 + a] += q * q

    # A marker axis that never moves has centred sums of pure rounding (the
    # mean of N equal values need not be that value), which would turn its
    # undefined r = 0/0 into an arbitrary number. Settle it exactly: rare, and
    # only series already within rounding of constant are scanned.
    for j in range(m):
        if counts[j] == 0:
            continue
        for a in range(3):
            if centred[j, 3 + a] <= _flat_floor_jit(counts[j], mean[j, a]) and _never_moves_jit(
                x_mm, x_columns[j], a, counted, j, 0, frames
            ):
                centred[j, a] = 0.0
                centred[j, 3 + a] = 0.0
            if centred[j, 6 + a] <= _flat_floor_jit(counts[j], mean[j, 3 + a]) and _never_moves_jit(
                y_mm, y_columns[j], a, counted, j, 0, frames
            ):
                centred[j, a] = 0.0
                centred[j, 6 + a] = 0.0
    if split:
        for g in range(g_count):
            start = g * per
            for j in range(m):
                n = cycle_counts[g, j]
                if n == 0:
                    continue
                for a in range(3):
                    if cycle_centred[g, j, 3 + a] <= _flat_floor_jit(
                        n, cycle_mean[g, j, a]
                    ) and _never_moves_jit(x_mm, x_columns[j], a, counted, j, start, start + per):
                        cycle_centred[g, j, a] = 0.0
                        cycle_centred[g, j, 3 + a] = 0.0
                    if cycle_centred[g, j, 6 + a] <= _flat_floor_jit(
                        n, cycle_mean[g, j, 3 + a]
                    ) and _never_moves_jit(y_mm, y_columns[j], a, counted, j, start, start + per):
                        cycle_centred[g, j, a] = 0.0
                        cycle_centred[g, j, 6 + a] = 0.0

    sums = np.empty((4, m, 3))
    abs_diff = np.empty((m, 3))
    rom = np.zeros((m, 3))
    cycle_sums = np.empty((5, g_count, m, 3))
    for j in range(m):
        for a in range(3):
            sums[0, j, a] = raw[j, 6 + a]
            sums[1, j, a] = centred[j, a]
            sums[2, j, a] = centred[j, 3 + a]
            sums[3, j, a] = centred[j, 6 + a]
            abs_diff[j, a] = extra[j, a]
            if counts[j] > 0:
                rom[j, a] = extra[j, 3 + a] - extra[j, 6 + a]
    if split:
        for g in range(g_count):
            for j in range(m):
                for a in range(3):
                    cycle_sums[0, g, j, a] = cycle_raw[g, j, 6 + a]
                    cycle_sums[1, g, j, a] = cycle_raw[g, j, 9 + a]
                    cycle_sums[2, g, j, a] = cycle_centred[g, j, a]
                    cycle_sums[3, g, j, a] = cycle_centred[g, j, 3 + a]
                    cycle_sums[4, g, j, a] = cycle_centred[g, j, 6 + a]
    else:
        # One cycle: its sums are the whole run's (the same numbers, not recomputed).
        for j in range(m):
            cycle_counts[0, j] = counts[j]
            for k in range(6):
                cycle_mean[0, j, k] = mean[j, k]
            for a in range(3):
                cycle_sums[0, 0, j, a] = sums[0, j, a]
                cycle_sums[1, 0, j, a] = abs_diff[j, a]
                cycle_sums[2, 0, j, a] = sums[1, j, a]
                cycle_sums[3, 0, j, a] = sums[2, j, a]
                cycle_sums[4, 0, j, a] = sums[3, j, a]
    return counts, sums, abs_diff, rom, mean, cycle_counts, cycle_sums, cycle_mean


_two_pass_sums_jit: Callable[..., tuple[np.ndarray, ...]] = njit(
    cache=True, nogil=True, error_model="numpy"
)(_two_pass_sums)


def kernel_input(positions_mm: np.ndarray) -> np.ndarray:
    """``positions_mm`` as the kernel reads it: C-ordered float64, copied only if it is not."""
    array = np.ascontiguousarray(positions_mm, dtype=np.float64)
    if array.ndim != 3 or array.shape[2] != 3:
        raise ValueError(f"positions_mm must have shape (frames, markers, 3), not {array.shape}")
    return array


def marker_sums(
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    x_columns: np.ndarray,
    y_columns: np.ndarray,
    frames: int,
    cycles: int = 1,
) -> MarkerSums:
    """The sums of the module docstring for the column pairs ``(x_columns[j], y_columns[j])``.

    ``x_mm``, ``y_mm``: ``(frames_x, markers_x, 3)`` and ``(frames_y, markers_y, 3)``,
    mm, NaN = missing; any layout (copied to C order only if not in it).
    ``x_columns``, ``y_columns``: ``(matched,)`` ``uintp`` column indices.
    ``frames``: n, compared index by index from 0; at most both arrays' frames.
    ``cycles``: G >= 1, the n frames cut into G runs of n / G frames (n a multiple of G),
    each summed on its own as well (the per-cycle fields).
    """
    x_mm, y_mm = kernel_input(x_mm), kernel_input(y_mm)
    if frames > x_mm.shape[0] or frames > y_mm.shape[0] or frames < 0:
        raise ValueError(f"cannot compare {frames} frames of {x_mm.shape[0]} and {y_mm.shape[0]}")
    if cycles < 1 or frames % cycles:
        raise ValueError(f"{frames} frames do not cut into {cycles} equal cycles")
    if x_columns.shape != y_columns.shape:
        raise ValueError("x_columns and y_columns must pair up one to one")
    if x_columns.size and (
        int(x_columns.max()) >= x_mm.shape[1] or int(y_columns.max()) >= y_mm.shape[1]
    ):
        raise ValueError("a column index is outside the positions array")
    found = _two_pass_sums_jit(
        x_mm, y_mm, _as_columns(x_columns), _as_columns(y_columns), int(frames), int(cycles)
    )
    return MarkerSums(*found)


def _as_columns(columns: np.ndarray) -> np.ndarray:
    # One dtype and layout for the index arrays, so the kernel has exactly one
    # compiled signature (the one cached on disk).
    return np.ascontiguousarray(columns, dtype=np.uintp)


def warm_up() -> float:
    """Compile (or load from the on-disk cache) the kernel; returns the seconds it took.

    Call once at process start so the first comparison is not the one paying
    for compilation. A compilation error propagates: there is no slower
    fallback to hide it behind.
    """
    started = time.perf_counter()
    tiny = np.zeros((2, 1, 3))
    columns = np.zeros(1, dtype=np.uintp)
    _two_pass_sums_jit(tiny, tiny, columns, columns, 2, 1)
    return time.perf_counter() - started
