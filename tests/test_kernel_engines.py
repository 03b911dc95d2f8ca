"""The kernel's two engines give the same bits: one kernel, not two answers (issue 10).

The compiled loop (``kernel_numba``, the worker's) and the numpy one
(``kernel_numpy``, a one-off command's) are compared field by field, bit by bit,
on random inputs with gaps, infinities, signed zeros, markers that never move
and sums that overflow, and on the corpus's real pairs through the whole
analysis (the result's JSON byte for byte). So are their sums about the
centroid path (``centroid_sums``) and the progression share made from them,
which also must not depend on the input's memory layout. The suite's kernel tests also run
on each engine (the ``each_kernel_engine`` fixture of tests/conftest.py).
"""

from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from services.analysis.pipeline import analyse
from services.analysis.progression import translation_share
from services.c3d import read_c3d
from services.indicators import kernel, kernel_numba, kernel_numpy
from services.indicators.kernel import CentroidSums, MarkerSums, centroid_sums, marker_sums
from services.options import parse_options
from tests.conftest import CORPUS

FIELDS = MarkerSums.__dataclass_fields__.keys()


def _bits(array: np.ndarray) -> tuple[str, tuple[int, ...], bytes]:
    # Bytes, not values: 0.0 == -0.0 and NaN != NaN would hide a difference.
    return array.dtype.str, array.shape, np.ascontiguousarray(array).tobytes()


def _assert_same_bits(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> None:
    assert len(a) == len(b) == len(FIELDS)
    for name, left, right in zip(FIELDS, a, b, strict=True):
        assert _bits(left) == _bits(right), name


def _both(
    x: np.ndarray, y: np.ndarray, xc: np.ndarray, yc: np.ndarray, frames: int, cycles: int
) -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    with np.errstate(all="ignore"):  # overflowing inputs are part of the test
        compiled = kernel_numba.two_pass_sums(x, y, xc, yc, frames, cycles)
        vectorised = kernel_numpy.two_pass_sums(x, y, xc, yc, frames, cycles)
    return compiled, vectorised


# Values a capture holds and the edges of float64: gaps (NaN, ±inf), signed
# zeros, a constant that fills whole columns (a marker that never moves).
_SPECIAL = st.sampled_from([np.nan, np.inf, -np.inf, 0.0, -0.0, 1234.5, 1e300, -1e-310])
_ELEMENTS = st.one_of(
    st.floats(-1e4, 1e4, allow_nan=False), st.floats(allow_nan=True, allow_infinity=True), _SPECIAL
)


@st.composite
def _inputs(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    cycles = draw(st.sampled_from([1, 1, 2, 3, 4]))
    frames = cycles * draw(st.integers(0, 12))
    markers_x, markers_y = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    # Each array may hold a frame or two more than the n compared.
    x_shape = (frames + draw(st.integers(0, 2)), markers_x, 3)
    y_shape = (frames + draw(st.integers(0, 2)), markers_y, 3)
    x = draw(hnp.arrays(np.float64, x_shape, elements=_ELEMENTS))
    y = draw(hnp.arrays(np.float64, y_shape, elements=_ELEMENTS))
    if draw(st.booleans()):  # one axis of one marker that never moves
        x[:, 0, draw(st.integers(0, 2))] = draw(_SPECIAL)
    matched = draw(st.integers(0, min(markers_x, markers_y)))
    xc = draw(st.permutations(range(markers_x)))[:matched]
    yc = draw(st.permutations(range(markers_y)))[:matched]
    return (
        x,
        y,
        np.asarray(xc, dtype=np.uintp),
        np.asarray(yc, dtype=np.uintp),
        frames,
        cycles,
    )


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_inputs())
def test_both_engines_give_the_same_bits_on_any_input(
    case: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int],
) -> None:
    _assert_same_bits(*_both(*case))


@pytest.mark.parametrize("seed", range(5))
def test_both_engines_give_the_same_bits_on_long_runs_with_occlusions(seed: int) -> None:
    # Lengths of real captures (hundreds of frames), far from the origin, with
    # occlusions in runs: the rounding of long in-order sums, which short
    # generated inputs do not reach.
    rng = np.random.default_rng(seed)
    frames, markers, cycles = 600, 12, [1, 2, 3, 4, 6][seed]
    x = rng.normal(0, 40, (frames, markers, 3)) + rng.uniform(-2000, 2000, (1, markers, 3))
    y = x[:, rng.permutation(markers)] * 1.01 + rng.normal(0, 2, (frames, markers, 3))
    for array in (x, y):
        starts = rng.integers(0, frames, 20)
        for start, column in zip(starts, rng.integers(0, markers, 20), strict=True):
            array[start : start + rng.integers(5, 40), column] = np.nan
    x[:, 3] = [-0.0, 5.0, 1e3]  # never moves, a zero of each sign
    columns = np.arange(markers, dtype=np.uintp)
    _assert_same_bits(*_both(x, y, columns, rng.permutation(columns), frames, cycles))


def _share_both(
    x: np.ndarray, columns: np.ndarray | None, frames: int | None
) -> tuple[tuple[CentroidSums, float | None], tuple[CentroidSums, float | None]]:
    """Each engine's centroid sums and share of the same input."""
    found = []
    before = kernel.current_engine()
    try:
        for engine in ("numba", "numpy"):
            kernel.use_engine(engine)
            with np.errstate(all="ignore"):  # overflowing inputs are part of the test
                found.append(
                    (
                        centroid_sums(x, columns, frames),
                        translation_share(x, columns=columns, frames=frames),
                    )
                )
    finally:
        kernel.use_engine(before)
    return found[0], found[1]


def _assert_same_share(
    left: tuple[CentroidSums, float | None], right: tuple[CentroidSums, float | None]
) -> None:
    assert _bits(left[0].counts) == _bits(right[0].counts)
    assert _bits(left[0].sums_mm2) == _bits(right[0].sums_mm2)
    if left[1] is None or right[1] is None:
        assert left[1] is right[1] is None
    else:
        assert _bits(np.float64(left[1])) == _bits(np.float64(right[1]))


@st.composite
def _recordings(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray | None, int | None]:
    """A recording with gaps, ±inf, signed zeros, markers never present or never moving,
    metres of lab offset; some columns of it (or all) and its first frames (or all)."""
    frames, markers = draw(st.integers(0, 14)), draw(st.integers(1, 5))
    x = draw(hnp.arrays(np.float64, (frames, markers, 3), elements=_ELEMENTS))
    if draw(st.booleans()):  # a lab offset of metres
        x += draw(st.sampled_from([1e3, -4e3, 1e7]))
    if frames and draw(st.booleans()):  # a marker that is never present
        x[:, draw(st.integers(0, markers - 1)), draw(st.integers(0, 2))] = np.nan
    if draw(st.booleans()):  # a marker that never moves
        x[:, draw(st.integers(0, markers - 1))] = draw(
            st.sampled_from([[0.0, -0.0, 5.0], [-0.0, -0.0, -0.0], [1234.5, -1e-310, 3e3]])
        )
    if draw(st.booleans()):  # a recording that never moves, markers apart
        x[:] = x[:1] if frames else x
    columns = None
    if draw(st.booleans()):
        chosen = draw(st.permutations(range(markers)))[: draw(st.integers(0, markers))]
        columns = np.asarray(chosen, dtype=np.uintp)
    used = draw(st.one_of(st.none(), st.integers(0, frames)))
    return x, columns, used


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_recordings())
def test_both_engines_give_the_same_share_bits_on_any_recording(
    case: tuple[np.ndarray, np.ndarray | None, int | None],
) -> None:
    x, columns, frames = case
    compiled, vectorised = _share_both(x, columns, frames)
    _assert_same_share(compiled, vectorised)
    # The same samples in another memory layout: the same bits, on either engine.
    strided = np.asfortranarray(x)
    _assert_same_share(compiled, _share_both(strided, columns, frames)[0])
    _assert_same_share(vectorised, _share_both(strided, columns, frames)[1])


@pytest.mark.parametrize("seed", range(3))
def test_the_share_is_the_same_bits_on_either_engine_and_layout_on_long_runs(seed: int) -> None:
    # A walk of metres with occlusions in runs (the rounding of long sums), read
    # contiguous, through a column permutation, and as a fancy-indexed copy.
    rng = np.random.default_rng(seed)
    frames, markers = 900, 20
    x = rng.normal(0, 40, (frames, markers, 3)) + rng.uniform(-900, 900, (1, markers, 3))
    x[:, :, 0] += 3000.0 + np.linspace(0.0, 4000.0, frames)[:, None]
    gaps = zip(rng.integers(0, frames, 25), rng.integers(0, markers, 25), strict=True)
    for start, column in gaps:
        x[start : start + rng.integers(5, 60), column] = np.nan
    x[:, 4] = np.nan  # a marker never seen
    order = rng.permutation(markers).astype(np.uintp)
    through = _share_both(x, order, frames - 7)
    _assert_same_share(*through)
    copied = _share_both(x[: frames - 7][:, order], None, None)
    _assert_same_share(through[0], copied[0])
    _assert_same_share(through[0], _share_both(np.asfortranarray(x), order, frames - 7)[1])
    assert through[0][1] is not None and 0.9 < through[0][1] < 1.0  # the walk dominates


def test_a_recording_that_never_moves_has_no_share_on_either_engine() -> None:
    # Markers metres apart, each still: every variance is exactly 0, not rounding.
    rng = np.random.default_rng(7)
    still = np.repeat(rng.uniform(-5000, 5000, (1, 6, 3)), 50, axis=0)
    still[10:20, 2] = np.nan  # a gap moves the centroid, but no marker moves
    compiled, vectorised = _share_both(still, None, None)
    _assert_same_share(compiled, vectorised)
    assert compiled[1] is None
    assert not compiled[0].sums_mm2[:2].any()  # Σ t and Σ t² exactly 0


def _pairs() -> list[tuple[str, str]]:
    with open(CORPUS / "PAIRS.tsv", newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    return [(r["file_a"], r["file_b"]) for r in rows if r["file_b"] != "(same file)"]


@pytest.fixture
def restore_engine() -> Iterator[None]:
    before = kernel.current_engine()
    yield
    kernel.use_engine(before)


@pytest.mark.usefixtures("restore_engine")
@pytest.mark.parametrize(("file_a", "file_b"), _pairs())
def test_a_real_pairs_result_is_the_same_bytes_on_either_engine(
    corpus: Path, file_a: str, file_b: str
) -> None:
    x, y = read_c3d(corpus / file_a), read_c3d(corpus / file_b)
    # The paper's comparison, and one that runs the aligned path (cycles cut,
    # resampled and paired) and the lag search's exact r.
    # And the share of the centroid path once it is removed (rounding about zero).
    for options in (
        None,
        {"cycles": {"mode": "auto"}},
        {"time": {"mode": "lag"}},
        {"space": {"mode": "translation", "translation": "centroid_path"}},
    ):
        parsed = parse_options(options)
        results = []
        for engine in ("numpy", "numba"):
            kernel.use_engine(engine)
            results.append(analyse(x, y, parsed).to_json())
        assert results[0] == results[1], options


@pytest.mark.usefixtures("restore_engine")
def test_the_engine_is_chosen_once_for_the_process() -> None:
    x = np.arange(24.0).reshape(4, 2, 3)
    columns = np.arange(2, dtype=np.uintp)
    assert kernel.warm_up() >= 0.0
    assert kernel.current_engine() == "numba"  # what the worker runs on after its warm-up
    compiled = marker_sums(x, x[::-1], columns, columns, 4)
    with pytest.raises(ValueError, match="no kernel engine 'fortran'"):
        kernel.use_engine("fortran")  # type: ignore[arg-type]
    assert kernel.current_engine() == "numba"  # a failed choice changes nothing
    kernel.use_engine("numpy")
    assert kernel.current_engine() == "numpy"
    vectorised = marker_sums(x, x[::-1], columns, columns, 4)
    _assert_same_bits(
        tuple(getattr(compiled, name) for name in FIELDS),
        tuple(getattr(vectorised, name) for name in FIELDS),
    )
    # And the numbers are the two-pass sums themselves (the reversal of an
    # arithmetic sequence: E = Σ (x - y)², r = -1 per axis).
    diff = x - x[::-1]
    assert np.array_equal(compiled.sums_mm2[0], (diff**2).sum(axis=0))
    assert np.array_equal(compiled.sums_mm2[1], -compiled.sums_mm2[2])
