"""The kernel of ``services.indicators.kernel`` as one compiled two-pass loop (numba).

The loops read the full ``(frames, markers, 3)`` arrays through the matched
column indices; a fancy-indexed copy of the two sub-arrays alone would cost as
much as the whole computation. Float64 throughout, no fastmath (which would let
the compiler reorder the sums or fuse a product into an addition), sums taken in
frame order as a plain loop would: ``kernel_numpy`` takes them in the same order
and so gets the same bits.

Importing numba and loading this loop from its on-disk cache costs 0.5 s or
more (at load 2.5; seconds on a busier machine), which a long-lived worker pays
once and a one-off command need not (see ``kernel.use_engine``). The cache is
keyed on this file only: a change to ``rounding.flat_floor``, which the loop
inlines, needs the cache cleared (``NUMBA_CACHE_DIR``, or
``__pycache__/kernel_numba.*.nbi``/``.nbc``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numba import njit

from services.indicators.rounding import flat_floor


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
_flat_floor_jit: Callable[..., float] = njit(inline="always")(flat_floor)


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
    """The arrays of ``MarkerSums``, in its field order, for inputs ``marker_sums`` checked.

    ``x_mm``, ``y_mm`` C-ordered float64; the columns ``uintp`` (one compiled
    signature, the one cached on disk).
    """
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


two_pass_sums: Callable[..., tuple[np.ndarray, ...]] = njit(
    cache=True, nogil=True, error_model="numpy"
)(_two_pass_sums)


def _centroid_sums(
    positions_mm: np.ndarray, columns: np.ndarray, frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """The arrays of ``CentroidSums`` (counts, then sums) for inputs ``centroid_sums`` checked.

    One pass over the frames in order. At each frame, a scalar loop over its
    markers reads the row (axis-major, into a small buffer), tells which
    markers are present and sums the centroid; then, per axis, one branch-free
    loop over the markers adds every channel's terms, which the compiler
    vectorises across channels (each channel's own sum still runs in frame
    order: 2x the speed of one loop doing both).
    """
    m = columns.shape[0]
    counts = np.zeros(m, np.int64)
    # [Σ t | Σ t² | Σ e | Σ e²] by axis, then marker: contiguous runs for the vector loop.
    acc = np.zeros((4, 3, m))
    # Each channel's first present x and x - c: the shifts of t and e.
    origin = np.zeros((3, m))
    d_origin = np.zeros((3, m))
    row = np.zeros((3, m))
    present = np.zeros(m, np.bool_)
    fresh = np.empty(m, np.int64)  # the markers first present at this frame
    for f in range(frames):
        k = 0
        new = 0
        c0 = 0.0
        c1 = 0.0
        c2 = 0.0
        for j in range(m):
            column = columns[j]
            x0 = positions_mm[f, column, 0]
            x1 = positions_mm[f, column, 1]
            x2 = positions_mm[f, column, 2]
            row[0, j] = x0
            row[1, j] = x1
            row[2, j] = x2
            # x - x is 0 for a finite x and NaN for NaN or ±inf: exact, and no
            # sum of huge coordinates can overflow into a false "missing".
            ok = (x0 - x0) + (x1 - x1) + (x2 - x2) == 0.0
            present[j] = ok
            if ok:
                k += 1
                c0 += x0
                c1 += x1
                c2 += x2
                if counts[j] == 0:
                    fresh[new] = j
                    new += 1
                counts[j] += 1
        if k == 0:
            continue
        c0 = c0 / k
        c1 = c1 / k
        c2 = c2 / k
        for a in range(3):
            c = c0 if a == 0 else (c1 if a == 1 else c2)
            values = row[a]
            shift_t = origin[a]
            shift_e = d_origin[a]
            for q in range(new):
                j = fresh[q]
                shift_t[j] = values[j]
                shift_e[j] = values[j] - c
            s_t = acc[0, a]
            s_tt = acc[1, a]
            s_e = acc[2, a]
            s_ee = acc[3, a]
            for j in range(m):
                v = values[j]
                t = v - shift_t[j]
                e = (v - c) - shift_e[j]
                # An absent marker adds +0.0, which changes no total (a total
                # from +0.0 is never -0.0): a select, where a branch would
                # keep the loop from vectorising.
                if not present[j]:
                    t = 0.0
                    e = 0.0
                s_t[j] += t
                s_tt[j] += t * t
                s_e[j] += e
                s_ee[j] += e * e
    sums = np.empty((4, m, 3))
    for q in range(4):
        for j in range(m):
            for a in range(3):
                sums[q, j, a] = acc[q, a, j]
    return counts, sums


centroid_sums: Callable[..., tuple[np.ndarray, np.ndarray]] = njit(
    cache=True, nogil=True, error_model="numpy"
)(_centroid_sums)
