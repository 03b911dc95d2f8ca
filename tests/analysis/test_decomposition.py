"""Each marker's difference decomposed: what is put into a candidate comes back out."""

from __future__ import annotations

import numpy as np
import pytest

from services.analysis.decomposition import (
    Decomposition,
    decompose_cycles,
    decompose_recordings,
)
from tests.analysis.halves import OFFSET_MM, Half, delayed, scaled, treadmill_halves

GAIN = 1.2
DELAY_PCT = 5.0


@pytest.fixture(scope="module")
def halves() -> tuple[Half, Half]:
    return treadmill_halves()


def _decompose(halves: tuple[Half, Half], positions: np.ndarray | None = None) -> Decomposition:
    reference, candidate = halves
    return decompose_cycles(
        reference.stack(), candidate.stack(positions), reference.recording.labels
    )


def _delay_frames(candidate: Half) -> float:
    mean_cycle = float(np.mean([c.end - c.start for c in candidate.cycles]))
    return DELAY_PCT / 100.0 * mean_cycle


@pytest.fixture(scope="module")
def unperturbed(halves: tuple[Half, Half]) -> Decomposition:
    return _decompose(halves)


def test_an_offset_moves_offset_mm_by_that_offset(
    halves: tuple[Half, Half], unperturbed: Decomposition
) -> None:
    moved = _decompose(halves, halves[1].recording.positions_mm + OFFSET_MM)
    for before, after in zip(unperturbed.markers, moved.markers, strict=True):
        assert before.offset_mm is not None and after.offset_mm is not None
        np.testing.assert_allclose(
            np.subtract(after.offset_mm, before.offset_mm), OFFSET_MM, atol=0.1
        )
        # Nothing else moves with a pure offset.
        assert after.gain == pytest.approx(before.gain, rel=1e-9)
        assert after.timing == pytest.approx(before.timing, abs=1e-9)
    assert moved.offset_mm is not None and unperturbed.offset_mm is not None
    np.testing.assert_allclose(
        np.subtract(moved.offset_mm, unperturbed.offset_mm), OFFSET_MM, atol=0.1
    )


def test_a_scale_about_the_mean_multiplies_gain(
    halves: tuple[Half, Half], unperturbed: Decomposition
) -> None:
    larger = _decompose(halves, scaled(halves[1].recording.positions_mm, GAIN))
    for before, after in zip(unperturbed.markers, larger.markers, strict=True):
        assert before.gain is not None and after.gain is not None
        for g0, g1 in zip(before.gain, after.gain, strict=True):
            assert g0 is not None and g1 is not None
            assert g1 / g0 == pytest.approx(GAIN, abs=0.02)
    assert larger.gain is not None and unperturbed.gain is not None
    for g0, g1 in zip(unperturbed.gain, larger.gain, strict=True):
        assert g0 is not None and g1 is not None and g1 / g0 == pytest.approx(GAIN, abs=0.02)


def test_data_delayed_by_five_percent_of_the_cycle_move_timing_by_five(
    halves: tuple[Half, Half], unperturbed: Decomposition
) -> None:
    frames = _delay_frames(halves[1])
    later = _decompose(halves, delayed(halves[1].recording.positions_mm, frames))
    for before, after in zip(unperturbed.markers, later.markers, strict=True):
        assert before.timing is not None and after.timing is not None
        assert after.timing - before.timing == pytest.approx(DELAY_PCT, abs=1.0)
    assert later.timing is not None and unperturbed.timing is not None
    assert later.timing - unperturbed.timing == pytest.approx(DELAY_PCT, abs=1.0)


def test_with_all_three_removed_the_shape_residual_is_what_it_was(
    halves: tuple[Half, Half], unperturbed: Decomposition
) -> None:
    positions = halves[1].recording.positions_mm
    frames = _delay_frames(halves[1])
    everything = _decompose(halves, delayed(scaled(positions, GAIN), frames) + OFFSET_MM)
    assert unperturbed.shape_rmse_mm is not None and everything.shape_rmse_mm is not None
    assert everything.shape_rmse_mm == pytest.approx(unperturbed.shape_rmse_mm, rel=0.10)
    ratios = [
        after.shape_rmse_mm / before.shape_rmse_mm
        for before, after in zip(unperturbed.markers, everything.markers, strict=True)
        if before.shape_rmse_mm and after.shape_rmse_mm
    ]
    # Per marker too, for nearly all: the fractional delay's interpolation and the
    # cycles' not quite periodic ends move a few toe markers by up to ~12 %.
    assert len(ratios) == len(unperturbed.markers)
    assert np.median(np.abs(np.subtract(ratios, 1.0))) < 0.02
    assert np.mean(np.abs(np.subtract(ratios, 1.0)) <= 0.10) >= 0.9


def _sine_cycles(
    cycles: int,
    points: int,
    shift_pct: float,
    gain: float,
    offset: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    """``(cycles, points, 1, 3)`` of offset + gain * (a periodic 3D curve, shift_pct later)."""
    t = np.linspace(0.0, 1.0, points) - shift_pct / 100.0
    base = np.stack(
        [40.0 * np.sin(2 * np.pi * t), 25.0 * np.cos(2 * np.pi * t), 10.0 * np.sin(4 * np.pi * t)],
        axis=1,
    )
    noise = rng.normal(0.0, 0.01, size=(cycles, points, 3))
    return (offset + gain * base + noise)[:, :, None, :]


def test_an_analytic_candidate_gives_back_its_offset_gain_and_timing() -> None:
    rng = np.random.default_rng(3)
    reference = _sine_cycles(6, 101, 0.0, 1.0, np.zeros(3), rng)
    candidate = _sine_cycles(5, 101, 7.5, 1.5, np.array([2.0, -4.0, 8.0]), rng)
    found = decompose_cycles(reference, candidate, ("m",))
    marker = found.markers[0]
    assert marker.offset_mm == pytest.approx((2.0, -4.0, 8.0), abs=0.01)
    assert marker.gain == pytest.approx((1.5, 1.5, 1.5), abs=0.001)
    assert marker.timing == pytest.approx(7.5, abs=0.05)
    # What remains is the noise (SD 0.01 mm, averaged over 5-6 cycles) and the
    # linear interpolation of the shift: far below a millimetre.
    assert marker.shape_rmse_mm is not None and marker.shape_rmse_mm < 0.05
    same = decompose_cycles(reference, reference, ("m",)).markers[0]
    assert same.offset_mm == (0.0, 0.0, 0.0) and same.timing == 0.0
    assert same.shape_rmse_mm == pytest.approx(0.0, abs=1e-12)


def test_the_pooled_figures_are_the_means_and_rms_over_markers(unperturbed: Decomposition) -> None:
    offsets = np.array([m.offset_mm for m in unperturbed.markers])
    gains = np.array([m.gain for m in unperturbed.markers], dtype=float)
    timings = np.array([m.timing for m in unperturbed.markers], dtype=float)
    shapes = np.array([m.shape_rmse_mm for m in unperturbed.markers], dtype=float)
    assert unperturbed.offset_mm == pytest.approx(tuple(offsets.mean(axis=0)), rel=1e-12)
    assert unperturbed.gain == pytest.approx(tuple(gains.mean(axis=0)), rel=1e-12)
    assert unperturbed.timing == pytest.approx(timings.mean(), rel=1e-12)
    assert unperturbed.shape_rmse_mm == pytest.approx(float(np.sqrt(np.mean(shapes**2))), rel=1e-12)
    assert unperturbed.to_dict()["timing_unit"] == "pct_cycle"


def test_without_cycles_timing_is_the_lag_in_seconds(halves: tuple[Half, Half]) -> None:
    reference = halves[0].recording.positions_mm[:, :5]
    lag = 7
    # The same movement 7 frames later and 10 mm higher.
    later = np.concatenate([np.repeat(reference[:1], lag, axis=0), reference[:-lag]])
    candidate = later + np.array([0.0, 0.0, 10.0])
    found = decompose_recordings(reference, candidate, ("a", "b", "c", "d", "e"), rate_hz=100.0)
    assert found.timing_unit == "s"
    expected_offsets = np.nanmean(candidate, axis=0) - np.nanmean(reference, axis=0)
    for m, marker in enumerate(found.markers):
        assert marker.timing == pytest.approx(lag / 100.0)
        # Over all frames, as the formula says (the 7 frames held and cut shift it a little).
        assert marker.offset_mm == pytest.approx(tuple(expected_offsets[m]), rel=1e-9)
        assert marker.shape_rmse_mm is not None and marker.shape_rmse_mm < 2.0


def test_a_marker_missing_throughout_has_a_reason() -> None:
    rng = np.random.default_rng(0)
    reference = _sine_cycles(4, 51, 0.0, 1.0, np.zeros(3), rng)
    candidate = reference.copy()
    candidate[:, 10] = np.nan
    marker = decompose_cycles(reference, candidate, ("m",)).markers[0]
    assert marker.offset_mm is None and marker.reason is not None


def test_without_cycles_a_marker_never_present_in_both_at_once_has_a_reason() -> None:
    rng = np.random.default_rng(1)
    reference = np.cumsum(rng.normal(size=(200, 1, 3)), axis=0)
    candidate = reference.copy()
    reference[100:] = np.nan
    candidate[:150] = np.nan  # 50 frames apart: no overlap within 10 frames of lag
    marker = decompose_recordings(reference, candidate, ("m",), 100.0, max_lag=10).markers[0]
    assert marker.timing is None and marker.reason is not None and "every lag" in marker.reason
    assert marker.offset_mm is not None  # the offset and gain need no overlap
