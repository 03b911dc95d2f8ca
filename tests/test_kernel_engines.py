"""The kernel's two engines give the same bits: one kernel, not two answers (issue 10).

The compiled loop (``kernel_numba``, the worker's) and the numpy one
(``kernel_numpy``, a one-off command's) are compared field by field, bit by bit,
on random inputs with gaps, infinities, signed zeros, markers that never move
and sums that overflow, and on the corpus's real pairs through the whole
analysis (the result's JSON byte for byte). The suite's kernel tests also run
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
from services.c3d import read_c3d
from services.indicators import kernel, kernel_numba, kernel_numpy
from services.indicators.kernel import MarkerSums, marker_sums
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
    for options in (None, {"cycles": {"mode": "auto"}}, {"time": {"mode": "lag"}}):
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
