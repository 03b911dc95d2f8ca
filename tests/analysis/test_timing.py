"""Lag search and DTW against brute-force loops written here, and on a real recording."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.analysis.timing import dtw, find_lag, overlap, pearson_by_lag, warp
from services.c3d.load import load_recording
from services.indicators.errors import NoOverlappingSamples
from tests.conftest import CORPUS

# Every test here, on each engine of the kernel (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("each_kernel_engine")

REAL = CORPUS / "gaitalytics/tests/treadmill_events.c3d"


def _pooled_r(x: np.ndarray, y: np.ndarray) -> float:
    """The paper's pooled r by its definition: channel means over samples present in both."""
    both = np.isfinite(x).all(axis=2) & np.isfinite(y).all(axis=2)
    cxy = cxx = cyy = 0.0
    for m in range(x.shape[1]):
        rows = both[:, m]
        if not rows.any():
            continue
        for a in range(3):
            dx = x[rows, m, a] - x[rows, m, a].mean()
            dy = y[rows, m, a] - y[rows, m, a].mean()
            cxy += float(dx @ dy)
            cxx += float(dx @ dx)
            cyy += float(dy @ dy)
    return cxy / math.sqrt(cxx * cyy) if cxx > 0 and cyy > 0 else math.nan


def _pair_by_lag(x: np.ndarray, y: np.ndarray, lag: int) -> tuple[np.ndarray, np.ndarray]:
    """Reference frame i with candidate frame i + lag, by an explicit loop."""
    rows = [(i, i + lag) for i in range(x.shape[0]) if 0 <= i + lag < y.shape[0]]
    return x[[i for i, _ in rows]], y[[j for _, j in rows]]


def _random_pair(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(37, 4, 3)) * 50 + 800
    y = rng.normal(size=(29, 4, 3)) * 50 - 300
    y[5:20] += 0.8 * (x[8:23] - 800)  # something to find at lag -3
    x[rng.random((37, 4)) < 0.15] = np.nan
    y[rng.random((29, 4)) < 0.15] = np.nan
    return x, y


# ---------------------------------------------------------------------------- lag


@pytest.mark.parametrize("max_lag", [5, 40])
def test_fft_pearson_matches_a_loop_over_a_short_or_clipped_range(max_lag: int) -> None:
    x, y = _random_pair(4)
    lags, r = pearson_by_lag(x, y, max_lag=max_lag)
    # Only lags with an overlap: -(37 - 1) <= lag <= 29 - 1.
    assert lags.tolist() == list(range(max(-max_lag, -36), min(max_lag, 28) + 1))
    for lag, value in zip(lags, r, strict=True):
        expected = _pooled_r(*_pair_by_lag(x, y, int(lag)))
        assert (math.isnan(value) and math.isnan(expected)) or value == pytest.approx(
            expected, abs=1e-9
        )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fft_pearson_matches_a_loop_over_lags(seed: int) -> None:
    x, y = _random_pair(seed)
    lags, r = pearson_by_lag(x, y, max_lag=28)
    assert lags.tolist() == list(range(-28, 29))
    for lag, value in zip(lags, r, strict=True):
        expected = _pooled_r(*_pair_by_lag(x, y, int(lag)))
        if math.isnan(expected):
            assert math.isnan(value)
        else:
            assert value == pytest.approx(expected, abs=1e-9), int(lag)
    found = find_lag(x, y, max_lag=28)
    brute = max(
        range(-28, 29),
        key=lambda lag: (np.nan_to_num(_pooled_r(*_pair_by_lag(x, y, lag)), nan=-2), -abs(lag)),
    )
    assert found.lag_frames == brute == -3
    assert found.pearson == pytest.approx(_pooled_r(*_pair_by_lag(x, y, brute)), abs=1e-12)
    assert found.max_lag_frames == 28
    assert found.overlap_frames == len(_pair_by_lag(x, y, brute)[0])


def test_default_search_range_is_half_the_shorter_recording() -> None:
    x, y = _random_pair(3)
    lags, _ = pearson_by_lag(x, y)
    assert (lags.min(), lags.max()) == (-14, 14)  # floor(29 / 2)
    assert find_lag(x, y).max_lag_frames == 14


def test_real_recording_shifted_by_12_frames() -> None:
    positions = load_recording(REAL).positions_mm.copy()
    # This file's markers are complete; knock out runs so that gaps are covered.
    positions[100:160, 3] = np.nan
    positions[500:520, 10:14] = np.nan
    positions[::7, 20] = np.nan
    # Candidate = reference without its first 12 frames: candidate frame i shows
    # reference frame i + 12, so i + lag matches i with lag = -12.
    early = find_lag(positions, positions[12:])
    assert early.lag_frames == -12
    assert abs(early.pearson - 1.0) <= 1e-12
    assert early.overlap_frames == positions.shape[0] - 12
    # The other way round: the candidate starts 12 frames later.
    late = find_lag(positions[12:], positions)
    assert late.lag_frames == 12
    assert abs(late.pearson - 1.0) <= 1e-12
    assert late.to_dict(100.0)["lag_s"] == pytest.approx(0.12)
    ref_part, cand_part = overlap(positions[12:], positions, late.lag_frames)
    np.testing.assert_array_equal(ref_part, cand_part)


def test_overlap_pairs_frame_i_with_frame_i_plus_lag() -> None:
    x = np.arange(10, dtype=np.float64)[:, None, None].repeat(3, axis=2)
    y = np.arange(7, dtype=np.float64)[:, None, None].repeat(3, axis=2)
    for lag in range(-12, 12):
        a, b = overlap(x, y, lag)
        ea, eb = _pair_by_lag(x, y, lag)
        np.testing.assert_array_equal(a, ea)
        np.testing.assert_array_equal(b, eb)


def test_ties_go_to_the_smallest_lag() -> None:
    # A sine with period 20 frames sampled exactly: r = 1 at lags 0, ±20, ...
    f = np.arange(200)
    wave = np.sin(2 * np.pi * f / 20)
    x = np.stack([wave, np.cos(2 * np.pi * f / 20), wave], axis=-1)[:, None, :]
    assert find_lag(x, x).lag_frames == 0
    assert find_lag(x[5:], x).lag_frames == 5


def test_nothing_in_common_raises() -> None:
    x = np.full((10, 2, 3), np.nan)
    with pytest.raises(NoOverlappingSamples):
        find_lag(x, np.ones((10, 2, 3)))


# ---------------------------------------------------------------------------- DTW


def _smooth(frames: int, markers: int, seed: int) -> np.ndarray:
    """Markers on slow, non-repeating paths (frame index t)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames, dtype=np.float64)[:, None, None]
    phase = rng.uniform(0, 2 * np.pi, size=(1, markers, 3))
    offset = rng.normal(scale=300, size=(1, markers, 3))
    return offset + 80 * np.sin(2 * np.pi * t / 97 + phase) + 0.3 * t


def _brute_dtw(x: np.ndarray, y: np.ndarray, window: int | None) -> float:
    """Plain DTW on squared Euclidean frame costs, dtaidistance's band; returns sqrt(total)."""
    fx, fy = x.reshape(len(x), -1), y.reshape(len(y), -1)
    r, c = len(fx), len(fy)
    total = np.full((r + 1, c + 1), np.inf)
    total[0, 0] = 0.0
    for i in range(r):
        for j in range(c):
            if window is not None and not (
                i - max(0, r - c) - window < j < i + max(0, c - r) + window
            ):
                continue
            cost = float(((fx[i] - fy[j]) ** 2).sum())
            total[i + 1, j + 1] = cost + min(total[i, j], total[i, j + 1], total[i + 1, j])
    return math.sqrt(total[r, c])


def test_identical_inputs_give_zero_and_the_diagonal() -> None:
    x = _smooth(300, 5, 0)
    result = dtw(x, x.copy())
    assert result.distance_mm == 0.0
    assert result.normalised_distance_mm == 0.0
    np.testing.assert_array_equal(result.path, np.column_stack([np.arange(300)] * 2))
    summary = result.path_summary(100.0)
    assert summary["max_deviation_frames"] == 0.0
    assert summary["length"] == 300 and len(summary["reference_frames"]) == 101


@pytest.mark.parametrize("window", [None, 3, 6])
def test_distance_matches_a_brute_force_dtw(window: int | None) -> None:
    rng = np.random.default_rng(11)
    x = rng.normal(size=(14, 3, 3)) * 10
    y = rng.normal(size=(18, 3, 3)) * 10
    # Full DTW is a window covering everything; an explicit window is dtaidistance's band.
    result = dtw(x, y, window_frames=18 if window is None else window)
    assert result.distance_mm == pytest.approx(_brute_dtw(x, y, window), rel=1e-12)
    assert result.window_frames == window
    k = len(result.path)
    assert result.normalised_distance_mm == pytest.approx(result.distance_mm / math.sqrt(k * 3))
    # The reported distance is the path's own: recompute it from warp().
    a, b = warp(x, y, result.path)
    assert result.distance_mm == pytest.approx(math.sqrt(float(((a - b) ** 2).sum())), rel=1e-12)
    steps = np.diff(result.path, axis=0)
    assert result.path[0].tolist() == [0, 0] and result.path[-1].tolist() == [13, 17]
    assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)


def test_a_time_stretched_copy_is_followed() -> None:
    n, stretch = 400, 1.25
    x = _smooth(n, 6, 1)
    # Candidate frame j shows reference time j / 1.25 (linear interpolation).
    m = int((n - 1) * stretch) + 1
    u = np.arange(m) / stretch
    i0 = np.minimum(np.floor(u).astype(int), n - 2)
    a = (u - i0)[:, None, None]
    y = (1 - a) * x[i0] + a * x[i0 + 1]
    result = dtw(x, y)
    i, j = result.path[:, 0], result.path[:, 1]
    assert np.abs(j - stretch * i).max() <= 2.0
    unaligned = x[: min(n, m)] - y[: min(n, m)]
    rmse_unaligned = math.sqrt(float((unaligned**2).sum(axis=2).mean()))
    assert result.normalised_distance_mm < 0.05 * rmse_unaligned
    summary = result.path_summary(100.0)
    expected = np.abs(i - j * (n / m))
    assert summary["max_deviation_frames"] == pytest.approx(expected.max())
    assert summary["mean_deviation_s"] == pytest.approx(expected.mean() / 100.0)
    assert summary["start"] == [0, 0] and summary["end"] == [n - 1, m - 1]


def test_gaps_are_filled_with_the_channel_mean() -> None:
    x = _smooth(60, 2, 2)
    y = x.copy()
    y[20:25, 1] = np.nan
    result = dtw(x, y, window_frames=60)
    filled = y.copy()
    filled[20:25, 1] = np.nanmean(y[:, 1], axis=0)
    a, b = warp(x, filled, result.path)
    assert result.distance_mm == pytest.approx(math.sqrt(float(((a - b) ** 2).sum())), rel=1e-12)
    assert result.distance_mm == pytest.approx(_brute_dtw(x, filled, None), rel=1e-12)


def test_real_recording_against_itself_delayed() -> None:
    positions = load_recording(REAL).positions_mm[:600]
    result = dtw(positions, positions[10:])
    # Every reference frame from 10 on has its exact twin: the path runs along it.
    tail = result.path[result.path[:, 0] >= 20]
    assert np.all(tail[:, 1] == tail[:, 0] - 10)
    assert result.to_dict(100.0)["window_s"] == pytest.approx(result.window_frames / 100.0)


def test_over_budget_searches_are_decimated(monkeypatch: pytest.MonkeyPatch) -> None:
    import services.analysis.timing as timing

    x = _smooth(101, 2, 3)
    # cells x features = 101 x 42 x 6 = 25452; a budget of a quarter forces d = 2.
    monkeypatch.setattr(timing, "DTW_BUDGET", 101 * 42 * 6 / 4)
    result = timing.dtw(x, x.copy(), window_frames=21)
    assert result.downsample == 2
    picks = np.arange(0, 101, 2)  # 0, 2, ..., 100: the last frame included
    np.testing.assert_array_equal(result.path, np.column_stack([picks, picks]))
    assert result.distance_mm == 0.0
