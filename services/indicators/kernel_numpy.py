"""The kernel of ``services.indicators.kernel`` in numpy: the same sums, the same bits.

What ``kernel_numba`` adds up one frame at a time, this takes from whole arrays,
in the same order, so that the two give bit-for-bit the same ``MarkerSums``:

* Every sum is a running total in frame order (``np.add.accumulate``, whose
  every step is ``total + next``), never ``np.sum``, whose order numpy does not
  promise (pairwise along a contiguous axis, which rounds differently). A sample that does not count
  adds +0.0 (which changes no total: an in-order total starting at +0.0 is never
  -0.0), and the finished totals get +0.0 once, as the loop's start from +0.0
  would give them (an accumulation starting at -0.0 can end at -0.0).
* The terms are the loop's own expressions, elementwise: ``x - y`` then its
  square, ``x - m`` with ``m = S / N``, no fused multiply-add in either.
* Range and "never moves" come from the maximum and minimum over the counted
  frames, which are exact whatever order numpy takes them in.

For a one-off comparison (the CLI) this costs milliseconds more than the
compiled loop and saves the second numba takes to import and load. Memory: a
few ``(frames, matched, 3)`` float64 temporaries, which a compared pair's
positions already are.
"""

from __future__ import annotations

import numpy as np

from services.indicators.rounding import flat_floor


def _in_order_total(terms: np.ndarray) -> np.ndarray:
    """Σ over axis 0 of ``terms``, added one index after another from +0.0."""
    if terms.shape[0] == 0:
        return np.zeros(terms.shape[1:])
    total: np.ndarray = np.add.accumulate(terms, axis=0)[-1] + 0.0
    return total


def _per_cycle(values: np.ndarray, cycles: int) -> np.ndarray:
    """``(frames, ...)`` as ``(per, cycles, ...)``: frame ``g * per + k`` at ``[k, g]``."""
    return np.swapaxes(values.reshape(cycles, values.shape[0] // cycles, *values.shape[1:]), 0, 1)


def _counted_range(x: np.ndarray, counted: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Max and min over axis 0 of ``x`` where ``counted`` (-inf and inf where none counts)."""
    return (
        np.where(counted, x, -np.inf).max(axis=0, initial=-np.inf),
        np.where(counted, x, np.inf).min(axis=0, initial=np.inf),
    )


def two_pass_sums(
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    x_columns: np.ndarray,
    y_columns: np.ndarray,
    frames: int,
    cycles: int,
) -> tuple[np.ndarray, ...]:
    """The arrays of ``MarkerSums``, in its field order, for inputs ``marker_sums`` checked."""
    m = x_columns.shape[0]
    g_count = max(cycles, 1)
    split = g_count > 1
    x = x_mm[:frames, x_columns]  # (n, m, 3)
    y = y_mm[:frames, y_columns]
    ok = np.isfinite(x).all(axis=2) & np.isfinite(y).all(axis=2)  # (n, m): counted
    okk = ok[:, :, None]
    with np.errstate(invalid="ignore", over="ignore"):
        # Pass 1: [x | y | (x - y)² | |x - y|] per frame, 0 where the frame does not count.
        d = x - y
        terms = np.where(okk[..., None], np.stack((x, y, d * d, np.abs(d)), axis=2), 0.0)
    counts = ok.sum(axis=0, dtype=np.int64)
    raw = _in_order_total(terms)  # (m, 4, 3)
    mean = np.zeros((m, 6))
    seen = counts > 0
    mean[seen] = raw[seen, :2].reshape(-1, 6) / counts[seen, None]
    x_max, x_min = _counted_range(x, okk)
    with np.errstate(invalid="ignore"):
        # The loop's max - min (+0.0 where both are zeros of either sign, as there).
        rom = np.where(seen[:, None], x_max - x_min + 0.0, 0.0)

    centred = _centred_sums(x, y, okk, mean[None, :, :3], mean[None, :, 3:])  # (m, 3, 3)
    x_flat = x_max == x_min  # the reference never moves over its counted frames
    y_max, y_min = _counted_range(y, okk)
    _settle_flat(centred, counts, mean, x_flat, y_max == y_min)

    sums = np.stack((raw[:, 2], centred[:, 0], centred[:, 1], centred[:, 2]))  # (4, m, 3)
    abs_diff = raw[:, 3].copy()
    if not split:
        # One cycle: its sums are the whole run's (the same numbers, not recomputed).
        cycle_sums = np.stack((sums[0], abs_diff, *sums[1:]))[:, None]
        return counts, sums, abs_diff, rom, mean, counts[None].copy(), cycle_sums, mean[None].copy()

    # The same per cycle, each cycle's frames in order, centred on its own means.
    terms_g = _per_cycle(terms, g_count)  # (per, G, m, 4, 3)
    ok_g = _per_cycle(okk, g_count)  # (per, G, m, 1)
    x_g, y_g = _per_cycle(x, g_count), _per_cycle(y, g_count)
    cycle_counts = ok_g[..., 0].sum(axis=0, dtype=np.int64)  # (G, m)
    cycle_raw = _in_order_total(terms_g)  # (G, m, 4, 3)
    cycle_mean = np.zeros((g_count, m, 6))
    seen_g = cycle_counts > 0
    cycle_mean[seen_g] = cycle_raw[seen_g, :2].reshape(-1, 6) / cycle_counts[seen_g, None]
    cycle_centred = _centred_sums(
        x_g, y_g, ok_g, cycle_mean[None, :, :, :3], cycle_mean[None, :, :, 3:]
    )  # (G, m, 3, 3)
    gx_max, gx_min = _counted_range(x_g, ok_g)
    gy_max, gy_min = _counted_range(y_g, ok_g)
    _settle_flat(cycle_centred, cycle_counts, cycle_mean, gx_max == gx_min, gy_max == gy_min)
    cycle_sums = np.stack(
        (
            cycle_raw[..., 2, :],
            cycle_raw[..., 3, :],
            cycle_centred[..., 0, :],
            cycle_centred[..., 1, :],
            cycle_centred[..., 2, :],
        )
    )  # (5, G, m, 3)
    return counts, sums, abs_diff, rom, mean, cycle_counts, cycle_sums, cycle_mean


def _centred_sums(
    x: np.ndarray, y: np.ndarray, ok: np.ndarray, mean_x: np.ndarray, mean_y: np.ndarray
) -> np.ndarray:
    """Pass 2: [C_xy | C_xx | C_yy] over axis 0, centred on the means given (broadcast)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p = x - mean_x
        q = y - mean_y
        terms = np.where(ok[..., None], np.stack((p * q, p * p, q * q), axis=-2), 0.0)
    return _in_order_total(terms)


def _settle_flat(
    centred: np.ndarray,
    counts: np.ndarray,
    mean: np.ndarray,
    x_never_moves: np.ndarray,
    y_never_moves: np.ndarray,
) -> None:
    """Zero, in place, the centred sums of the axes that never move (see kernel_numba).

    A marker axis that never moves has centred sums of pure rounding, which
    would turn its undefined r = 0/0 into an arbitrary number. ``centred``:
    ``(..., 3, 3)`` [C_xy | C_xx | C_yy] by axis, ``counts`` and ``mean`` the
    matching ``(...)`` and ``(..., 6)``; the scans exact (max == min).
    """
    n = counts[..., None].astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        x_flat = (centred[..., 1, :] <= flat_floor(n, mean[..., :3])) & x_never_moves
        y_flat = (centred[..., 2, :] <= flat_floor(n, mean[..., 3:])) & y_never_moves
    x_flat &= counts[..., None] > 0
    y_flat &= counts[..., None] > 0
    centred[..., 0, :][x_flat | y_flat] = 0.0
    centred[..., 1, :][x_flat] = 0.0
    centred[..., 2, :][y_flat] = 0.0
