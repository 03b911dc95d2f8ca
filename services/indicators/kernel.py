"""The sums every indicator is made of, in two passes over the frames in order.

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
cancellation on a marker that barely moves far from the origin. Float64
throughout, every sum taken in frame order as a plain loop would.

Beside them, ``centroid_sums``: the one-pass sums of each channel about the
path of the markers' centroid, from which ``services.analysis.progression``
measures how much of a recording's variance that common path explains.

The kernel has two implementations that give the same bits, not two answers:
a compiled loop (``kernel_numba``: fastest per call, about a second to import
numba and load it) and whole-array numpy (``kernel_numpy``: no start-up cost).
Which one runs is chosen once per process, here: numpy until ``warm_up`` (or
``use_engine("numba")``) loads the compiled loop, as the worker does at start;
a one-off command (the CLI's ``compare``) never pays for numba.
tests/test_kernel_engines.py holds them to the same bits.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, TypeAlias

import numpy as np

from services.indicators import kernel_numpy

Engine: TypeAlias = Literal["numpy", "numba"]
_Sums: TypeAlias = Callable[..., tuple[np.ndarray, ...]]


@dataclass(frozen=True, slots=True)
class _Loops:
    """One engine's implementations, chosen together."""

    two_pass_sums: _Sums
    centroid_sums: _Sums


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


@dataclass(frozen=True, slots=True, eq=False)
class CentroidSums:
    """Each channel's sums about the centroid path ``c(f)`` of the markers present at frame f.

    A marker counts at a frame when its three coordinates are finite; ``c(f)``
    is the mean of the counted markers (summed in column order). For channel
    (j, a), over its N_j counted frames in order, with ``t = x - x(f_j)`` and
    ``e = (x - c) - (x - c)(f_j)`` about the values at the marker's first
    counted frame f_j (so that a channel that never moves sums exact zeros,
    and metres of lab offset cost no digits): ``sums_mm2`` ``(4, matched, 3)``
    stacks Σ t, Σ t², Σ e, Σ e² in that order; ``counts`` ``(matched,)`` int64
    is N_j.
    """

    counts: np.ndarray  # (matched,) N_j
    sums_mm2: np.ndarray  # (4, matched, 3): Σ t, Σ t², Σ e, Σ e²


# The process's one choice of implementation (see the module docstring).
_engine: Engine = "numpy"
_loops = _Loops(kernel_numpy.two_pass_sums, kernel_numpy.centroid_sums)


def _implementation(engine: Engine) -> _Loops:
    if engine == "numpy":
        return _Loops(kernel_numpy.two_pass_sums, kernel_numpy.centroid_sums)
    if engine == "numba":
        # Imported here: numba's import alone is most of a one-off command's start.
        from services.indicators import kernel_numba

        return _Loops(kernel_numba.two_pass_sums, kernel_numba.centroid_sums)
    raise ValueError(f"no kernel engine {engine!r} (numpy or numba)")


def use_engine(engine: Engine) -> float:
    """Run every later ``marker_sums`` of this process on ``engine``; returns the seconds it took.

    "numba" compiles the loop (or loads it from numba's on-disk cache) before it
    is chosen, so the first comparison does not pay for it, and a compilation
    error propagates: there is no slower path to hide it behind. The choice is
    the process's, not a call's: both engines give the same bits.
    """
    global _engine, _loops
    started = time.perf_counter()
    implementation = _implementation(engine)
    tiny = np.zeros((2, 1, 3))
    columns = np.zeros(1, dtype=np.uintp)
    implementation.two_pass_sums(tiny, tiny, columns, columns, 2, 1)
    implementation.centroid_sums(tiny, columns, 2)
    _engine, _loops = engine, implementation
    return time.perf_counter() - started


def current_engine() -> Engine:
    """The engine ``marker_sums`` runs on in this process."""
    return _engine


def warm_up() -> float:
    """Load the compiled kernel and use it from now on (``use_engine("numba")``); seconds taken.

    Call once at the start of a process that compares many pairs (the worker).
    """
    return use_engine("numba")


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
    found = _loops.two_pass_sums(
        x_mm, y_mm, _as_columns(x_columns), _as_columns(y_columns), int(frames), int(cycles)
    )
    return MarkerSums(*found)


def centroid_sums(
    positions_mm: np.ndarray, columns: np.ndarray | None = None, frames: int | None = None
) -> CentroidSums:
    """The sums of ``CentroidSums`` over the columns ``columns`` and the first ``frames`` frames.

    ``positions_mm``: ``(frames_x, markers_x, 3)``, mm, NaN = missing; any layout
    (copied to C order only if not in it: the sums are the same bits either way).
    ``columns``: ``(matched,)`` column indices, None for every column in order;
    ``frames``: None for all of them.
    """
    x = kernel_input(positions_mm)
    n = x.shape[0] if frames is None else int(frames)
    if not 0 <= n <= x.shape[0]:
        raise ValueError(f"cannot sum {n} frames of {x.shape[0]}")
    chosen = np.arange(x.shape[1], dtype=np.uintp) if columns is None else _as_columns(columns)
    if chosen.ndim != 1 or (chosen.size and int(chosen.max()) >= x.shape[1]):
        raise ValueError("a column index is outside the positions array")
    counts, sums = _loops.centroid_sums(x, chosen, n)
    return CentroidSums(counts, sums)


def _as_columns(columns: np.ndarray) -> np.ndarray:
    # One dtype and layout for the index arrays, so the compiled loop has exactly
    # one signature (the one cached on disk).
    return np.ascontiguousarray(columns, dtype=np.uintp)
