"""The kernel of ``services.indicators.kernel`` in numpy: the same sums, the same bits.

What ``kernel_numba`` adds up one frame at a time, this takes from whole arrays,
in the same order, so that the two give bit-for-bit the same ``MarkerSums``:

* Every sum is a running total in frame order, ``total += row`` from +0.0 one
  frame at a time over every (marker, axis) at once, never ``np.sum``, whose
  order numpy does not promise (pairwise along a contiguous axis, which rounds
  differently). A sample that does not count adds +0.0, which changes no
  total: an in-order total starting at +0.0 is never -0.0.
* The terms are the loop's own expressions, elementwise: ``x - y`` then its
  square, ``x - m`` with ``m = S / N``, no fused multiply-add in either.
* Range and "never moves" come from the maximum and minimum over the counted
  frames, which are exact whatever order numpy takes them in.

* The range's max - min gets +0.0, as the loop's does implicitly: where both
  are zeros of different signs (an axis that is 0 throughout), numpy may pick
  either zero, the loop always the first counted one.

Speed (benchmarks/bench_indicators.py): about 25 ms at 3000 frames x 50
markers, where the compiled loop takes 2 ms; for a one-off comparison (the CLI)
that is far less than the 0.5-1 s numba takes to import and load. Memory: the
pass's terms, 4 x (3 x frames x matched) float64 (14 MB at 3000 x 50).
"""

from __future__ import annotations

import numpy as np

from services.indicators.rounding import flat_floor


def _in_order_total(terms: np.ndarray, axis: int = 0) -> np.ndarray:
    """Σ over ``axis`` of ``terms``, added one index after another from +0.0, as the loop does.

    A Python loop over the frames, each one vectorised addition over everything
    else: in order by construction, and 15 times faster than
    ``np.add.accumulate`` (which also promises the order) at 3000 x 50 markers.
    """
    rows = np.moveaxis(terms, axis, 0)
    total = np.zeros(rows.shape[1:])
    for row in rows:
        total += row
    return total


def _counted_range(x: np.ndarray, counted: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Max and min over ``axis`` of ``x`` where ``counted`` (-inf and inf where none counts)."""
    return (
        np.where(counted, x, -np.inf).max(axis=axis, initial=-np.inf),
        np.where(counted, x, np.inf).min(axis=axis, initial=np.inf),
    )


def _axes_last(array: np.ndarray) -> np.ndarray:
    """``(..., 3, m)`` as the C-ordered ``(..., m, 3)`` the compiled loop returns."""
    return np.ascontiguousarray(np.swapaxes(array, -1, -2))


def _means(raw: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """m_x, m_y ``(..., 3, m)`` = S / N from pass 1's ``(..., 4, 3, m)`` sums; 0 where N = 0."""
    n = np.broadcast_to(counts[..., None, :], raw[..., 0, :, :].shape)
    seen = n > 0
    mean_x = np.divide(raw[..., 0, :, :], n, out=np.zeros(n.shape), where=seen)
    mean_y = np.divide(raw[..., 1, :, :], n, out=np.zeros(n.shape), where=seen)
    return mean_x, mean_y


def two_pass_sums(
    x_mm: np.ndarray,
    y_mm: np.ndarray,
    x_columns: np.ndarray,
    y_columns: np.ndarray,
    frames: int,
    cycles: int,
) -> tuple[np.ndarray, ...]:
    """The arrays of ``MarkerSums``, in its field order, for inputs ``marker_sums`` checked.

    Internally axis before marker, ``(frames, 3, m)``, so that every operation
    runs over runs of m contiguous values rather than triples.
    """
    m = x_columns.shape[0]
    g_count = max(cycles, 1)
    x = np.ascontiguousarray(np.swapaxes(x_mm[:frames, x_columns], 1, 2))  # (n, 3, m)
    y = np.ascontiguousarray(np.swapaxes(y_mm[:frames, y_columns], 1, 2))
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y).all(axis=1)  # (n, m): counted
    left_out = ~ok[:, None, None, :]
    # Pass 1: [x | y | (x - y)² | |x - y|] per frame, 0 where it does not count.
    terms = np.empty((frames, 4, 3, m))
    terms[:, 0] = x
    terms[:, 1] = y
    with np.errstate(invalid="ignore", over="ignore"):
        d = np.subtract(x, y, out=terms[:, 2])
        np.absolute(d, out=terms[:, 3])
        np.multiply(d, d, out=d)
    np.copyto(terms, 0.0, where=left_out)
    counts = ok.sum(axis=0, dtype=np.int64)  # (m,)
    raw = _in_order_total(terms)  # (4, 3, m)
    mean_x, mean_y = _means(raw, counts)
    counted = ok[:, None, :]
    x_max, x_min = _counted_range(x, counted, axis=0)  # (3, m)
    y_max, y_min = _counted_range(y, counted, axis=0)
    with np.errstate(invalid="ignore"):
        # The loop's max - min: +0.0 also where both are zeros, of either sign.
        rom = np.where(counts > 0, x_max - x_min + 0.0, 0.0)
    centred = _centred_sums(x, y, left_out, mean_x, mean_y, axis=0)  # (3, 3, m)
    _settle_flat(centred, counts, mean_x, mean_y, x_max == x_min, y_max == y_min)

    sums = _axes_last(np.stack((raw[2], *centred)))  # (4, m, 3)
    abs_diff = _axes_last(raw[3])
    means = np.concatenate((_axes_last(mean_x), _axes_last(mean_y)), axis=-1)  # (m, 6)
    if g_count == 1:
        # One cycle: its sums are the whole run's (the same numbers, not recomputed).
        cycle_sums = np.stack((sums[0], abs_diff, *sums[1:]))[:, None]
        return (
            counts,
            sums,
            abs_diff,
            _axes_last(rom),
            means,
            counts[None].copy(),
            cycle_sums,
            means[None].copy(),
        )

    # The same per cycle, each cycle's frames in order, centred on its own means.
    per = frames // g_count
    terms_g = terms.reshape(g_count, per, 4, 3, m)
    x_g, y_g = x.reshape(g_count, per, 3, m), y.reshape(g_count, per, 3, m)
    ok_g = ok.reshape(g_count, per, m)
    cycle_counts = ok_g.sum(axis=1, dtype=np.int64)  # (G, m)
    cycle_raw = _in_order_total(terms_g, axis=1)  # (G, 4, 3, m)
    cycle_mean_x, cycle_mean_y = _means(cycle_raw, cycle_counts)  # (G, 3, m)
    left_out_g = ~ok_g[:, :, None, None, :]
    cycle_centred = _centred_sums(
        x_g, y_g, left_out_g, cycle_mean_x[:, None], cycle_mean_y[:, None], axis=1
    )  # (G, 3, 3, m)
    gx_max, gx_min = _counted_range(x_g, ok_g[:, :, None, :], axis=1)
    gy_max, gy_min = _counted_range(y_g, ok_g[:, :, None, :], axis=1)
    _settle_flat(
        cycle_centred, cycle_counts, cycle_mean_x, cycle_mean_y, gx_max == gx_min, gy_max == gy_min
    )
    cycle_sums = _axes_last(
        np.stack(
            (
                cycle_raw[:, 2],
                cycle_raw[:, 3],
                cycle_centred[:, 0],
                cycle_centred[:, 1],
                cycle_centred[:, 2],
            )
        )
    )  # (5, G, m, 3)
    cycle_means = np.concatenate((_axes_last(cycle_mean_x), _axes_last(cycle_mean_y)), axis=-1)
    return counts, sums, abs_diff, _axes_last(rom), means, cycle_counts, cycle_sums, cycle_means


def _centred_sums(
    x: np.ndarray,
    y: np.ndarray,
    left_out: np.ndarray,
    mean_x: np.ndarray,
    mean_y: np.ndarray,
    axis: int,
) -> np.ndarray:
    """Pass 2: [C_xy | C_xx | C_yy] summed over the frames ``axis``, around the means given.

    ``x``, ``y``: ``(..., 3, m)``; the means broadcast against them; ``left_out``
    against the ``(..., 3 [sum], 3, m)`` terms.
    """
    terms = np.empty((*x.shape[:-2], 3, *x.shape[-2:]))
    with np.errstate(invalid="ignore", over="ignore"):
        p = np.subtract(x, mean_x, out=terms[..., 1, :, :])
        q = np.subtract(y, mean_y, out=terms[..., 2, :, :])
        np.multiply(p, q, out=terms[..., 0, :, :])
        np.multiply(p, p, out=p)
        np.multiply(q, q, out=q)
    np.copyto(terms, 0.0, where=left_out)
    return _in_order_total(terms, axis=axis)


def _settle_flat(
    centred: np.ndarray,
    counts: np.ndarray,
    mean_x: np.ndarray,
    mean_y: np.ndarray,
    x_never_moves: np.ndarray,
    y_never_moves: np.ndarray,
) -> None:
    """Zero, in place, the centred sums of the axes that never move (as ``kernel_numba`` does).

    A marker axis that never moves has centred sums of pure rounding, which
    would turn its undefined r = 0/0 into an arbitrary number. ``centred``:
    ``(..., 3, 3, m)`` [C_xy | C_xx | C_yy] by axis; ``counts`` ``(..., m)``; the
    means and the exact scans (max == min over the counted frames) ``(..., 3, m)``.
    """
    n = counts[..., None, :].astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):
        x_flat = (centred[..., 1, :, :] <= flat_floor(n, mean_x)) & x_never_moves
        y_flat = (centred[..., 2, :, :] <= flat_floor(n, mean_y)) & y_never_moves
    x_flat &= n > 0
    y_flat &= n > 0
    centred[..., 0, :, :][x_flat | y_flat] = 0.0
    centred[..., 1, :, :][x_flat] = 0.0
    centred[..., 2, :, :][y_flat] = 0.0


def centroid_sums(
    positions_mm: np.ndarray, columns: np.ndarray, frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """The arrays of ``CentroidSums`` (counts, then sums), as ``kernel_numba`` adds them up.

    The centroid's sum runs over the markers in column order and every channel
    sum over the frames in order, each from +0.0 with +0.0 for what does not
    count; the terms are the loop's own expressions. Marker-major inside,
    ``(frames, markers, 3)`` as given: every step is elementwise or one of the
    two in-order totals, so the layout of the input changes nothing.
    """
    m = columns.shape[0]
    if frames == 0:  # nothing counts (and no frame to take an origin from)
        return np.zeros(m, dtype=np.int64), np.zeros((4, m, 3))
    x = positions_mm[:frames, columns]  # (n, m, 3)
    # Present: all three coordinates finite (plane by plane: 5x faster than .all(axis=2)).
    ok = np.isfinite(x[..., 0]) & np.isfinite(x[..., 1]) & np.isfinite(x[..., 2])  # (n, m)
    left_out = ~ok[:, None, :, None]
    k = ok.sum(axis=1, dtype=np.int64)  # (n,)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        centroid = _in_order_total(np.where(ok[:, :, None], x, 0.0), axis=1)  # (n, 3)
        np.divide(centroid, k[:, None], out=centroid, where=k[:, None] > 0)
        first = np.argmax(ok, axis=0)  # (m,): a marker's first present frame (0 if none)
        markers = np.arange(m)
        terms = np.empty((frames, 4, m, 3))
        d = np.subtract(x, centroid[:, None, :], out=terms[:, 2])
        np.subtract(x, x[first, markers], out=terms[:, 0])
        np.subtract(d, d[first, markers], out=d)
        np.multiply(terms[:, 0], terms[:, 0], out=terms[:, 1])
        np.multiply(terms[:, 2], terms[:, 2], out=terms[:, 3])
    np.copyto(terms, 0.0, where=left_out)
    return ok.sum(axis=0, dtype=np.int64), _in_order_total(terms)
