"""The waveform indicators against closed forms worked out by hand, plain loops and ``compare``."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from services.analysis.measures import COMPLEX, NO_SAMPLES, pooled_only, waveform_indicators
from services.c3d.recording import FileInfo, Recording
from services.indicators import compare

# Every test here, on each engine of the kernel (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("each_kernel_engine")

AXES = ("x", "y", "z")
F = 100  # frames per cycle in the synthetic curves
PERIODS = 2  # full periods of every sine over a cycle


def sines(
    amplitudes: tuple[float, float, float], *, cycles: int = 1, markers: int = 1
) -> np.ndarray:
    """``(cycles, F, markers, 3)``: A_a sin(2π k f / F + φ_a) over k full periods, zero mean.

    Over full periods of evenly spaced samples Σ_f sin = 0 and Σ_f sin² = F / 2
    exactly (the sums of cos(2θ) vanish since 2k is not a multiple of F).
    """
    t = 2.0 * np.pi * PERIODS * np.arange(F) / F
    phase = np.array([0.0, 0.7, 1.9])
    one = np.array(amplitudes) * np.sin(t[:, None] + phase)  # (F, 3)
    return np.broadcast_to(one[None, :, None, :], (cycles, F, markers, 3)).copy()


def as_dict(
    x: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None, labels: list[str] | None = None
) -> dict[str, Any]:
    names = labels or [f"M{j}" for j in range(x.shape[2])]
    found = waveform_indicators(x, y, names, weights).to_dict()
    json.dumps(found, allow_nan=False)  # JSON-ready, never NaN or inf
    return found


def recording(positions_mm: np.ndarray, labels: list[str]) -> Recording:
    return Recording(
        positions_mm=positions_mm,
        labels=tuple(labels),
        match_keys=tuple(label.casefold() for label in labels),
        rate_hz=100.0,
        first_frame=1,
        units="mm",
        info=FileInfo(processor="intel", storage="float"),
    )


def assert_close(actual: Any, expected: Any, path: str = "") -> None:
    """Equal structure; floats to 1e-9 relative, 1e-9 absolute."""
    if isinstance(expected, dict):
        assert set(actual) == set(expected), path
        for key in expected:
            assert_close(actual[key], expected[key], f"{path}.{key}")
    elif isinstance(expected, list):
        assert len(actual) == len(expected), path
        for k, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_close(a, e, f"{path}[{k}]")
    elif isinstance(expected, float) and actual is not None:
        assert actual == pytest.approx(expected, rel=1e-9, abs=1e-9), path
    else:
        assert actual == expected, path


# --- closed forms ----------------------------------------------------------------------------


def test_identical_curves_are_perfectly_similar() -> None:
    x = 1000.0 + sines((80.0, 40.0, 10.0), cycles=3, markers=2)
    found = as_dict(x, x.copy())
    for level in [found["pooled"], *found["per_axis"].values(), found["per_marker"][0]]:
        assert level["cmc"] == 1.0
        assert level["mse"] == 0.0
        assert level["mae"] == 0.0
        assert level["pearson"] == pytest.approx(1.0, abs=1e-12)
        assert level["linear_fit"]["a1"] == pytest.approx(1.0, abs=1e-12)
        assert level["linear_fit"]["a0"] == pytest.approx(0.0, abs=1e-9)
        assert level["linear_fit"]["r2"] == pytest.approx(1.0, abs=1e-12)
    assert "undefined" not in found
    assert found["samples"] == 3 * F * 2


def test_constant_offset_moves_a0_mae_rmse_and_cmc_as_derived() -> None:
    """Y = X + c with X_a = A_a sin over full periods, G cycles of F frames.

    Within a frame the two values sit c/2 either side of their mean, so
    Σ_p (Y_gpf - Ȳ_gf)² = c²/2, and over G F frames divided by G F (P - 1) = G F
    the between-protocol variance is W = c²/2. Around the cycle mean Ȳ_g = c/2:
    Σ_p Σ_f (Y_gpf - Ȳ_g)² = Σ_f (x - c/2)² + (x + c/2)² = 2 Σ x² + F c²/2
    = F A² + F c²/2, divided by P F - 1 = 2F - 1 per cycle: T = F (A² + c²/2) / (2F - 1).
    CMC = sqrt(1 - W / T) = sqrt(1 - c² (2F - 1) / (F (2A² + c²))).
    """
    amplitudes, c = (80.0, 40.0, 10.0), 6.0
    x = sines(amplitudes, cycles=3)
    found = as_dict(x, x + c)
    marker = found["per_marker"][0]
    for a, name in enumerate(AXES):
        axis = marker["per_axis"][name]
        big_a = amplitudes[a]
        expected_cmc = math.sqrt(1.0 - c * c * (2 * F - 1) / (F * (2 * big_a**2 + c * c)))
        assert axis["cmc"] == pytest.approx(expected_cmc, rel=1e-12)
        assert axis["linear_fit"]["a0"] == pytest.approx(c, rel=1e-9)
        assert axis["linear_fit"]["a1"] == pytest.approx(1.0, rel=1e-12)
        assert axis["linear_fit"]["r2"] == pytest.approx(1.0, rel=1e-12)
        assert axis["mae"] == pytest.approx(c, rel=1e-12)
        assert axis["rmse"] == pytest.approx(c, rel=1e-12)
        assert axis["pearson"] == pytest.approx(1.0, rel=1e-12)
    assert found["pooled"]["mae"] == pytest.approx(c, rel=1e-12)
    assert found["pooled"]["rmse"] == pytest.approx(c, rel=1e-12)
    # The marker's CMC is the mean of its three axes' CMCs.
    per_axis = [marker["per_axis"][name]["cmc"] for name in AXES]
    assert marker["cmc"] == pytest.approx(sum(per_axis) / 3, rel=1e-12)


def test_scaled_curve_gives_the_factor_as_a1() -> None:
    """Y = k X about a zero-mean X: a1 = k, a0 = 0. Scaled about the mean B instead,
    Y = B + k (X - B): a1 = k and a0 = m_y - a1 m_x = B - k B = B (1 - k)."""
    k, base = 1.3, 250.0
    x = sines((80.0, 40.0, 10.0))
    zero_mean = as_dict(x, k * x)["pooled"]["linear_fit"]
    assert zero_mean["a1"] == pytest.approx(k, rel=1e-12)
    assert zero_mean["a0"] == pytest.approx(0.0, abs=1e-9)
    assert zero_mean["r2"] == pytest.approx(1.0, rel=1e-12)
    shifted = as_dict(base + x, base + k * x)["pooled"]["linear_fit"]
    assert shifted["a1"] == pytest.approx(k, rel=1e-12)
    assert shifted["a0"] == pytest.approx(base * (1 - k), rel=1e-9)


def test_rmse_pct_rom_of_a_known_offset_on_known_ranges() -> None:
    """Ramps 0..R_a with R = (200, 100, 50) mm and an offset of 5 mm: RMSE = 5 mm on
    every axis, so 100 · 5 / R_a = 2.5, 5, 10 %; over the marker 100 · 5 / mean(R)
    = 500 / (350 / 3) %."""
    ranges = np.array([200.0, 100.0, 50.0])
    x = (np.linspace(0.0, 1.0, F)[:, None] * ranges)[None, :, None, :]
    found = as_dict(x, x + 5.0)
    marker = found["per_marker"][0]
    for name, expected in zip(AXES, (2.5, 5.0, 10.0), strict=True):
        assert marker["per_axis"][name]["rmse_pct_rom"] == pytest.approx(expected, rel=1e-12)
        assert found["per_axis"][name]["rmse_pct_rom"] == pytest.approx(expected, rel=1e-12)
    assert marker["rmse_pct_rom"] == pytest.approx(500.0 / (350.0 / 3.0), rel=1e-12)
    assert found["pooled"]["rmse_pct_rom"] == pytest.approx(500.0 / (350.0 / 3.0), rel=1e-12)


def test_mae_pools_absolute_differences_over_axes() -> None:
    """Only x is off, by -4 mm: |x - y| sums to 4 F over 3 F values, MAE = 4/3 mm."""
    x = sines((80.0, 40.0, 10.0))
    y = x.copy()
    y[..., 0] -= 4.0
    found = as_dict(x, y)
    assert found["pooled"]["mae"] == pytest.approx(4.0 / 3.0, rel=1e-12)
    assert found["per_axis"]["x"]["mae"] == pytest.approx(4.0, rel=1e-12)
    assert found["per_axis"]["y"]["mae"] == 0.0
    assert found["pooled"]["mse"] == pytest.approx(16.0 / 3.0, rel=1e-12)


def test_a_candidate_mirrored_in_y_is_suspected() -> None:
    """Y = X with y negated. With channel variances V_a = F A_a² / 2 the plain pooled r is
    (V_x - V_y + V_z) / (V_x + V_y + V_z); negating y again gives 1; negating x gives
    (-V_x - V_y + V_z) / ΣV."""
    amplitudes = (30.0, 60.0, 20.0)
    v = np.array(amplitudes) ** 2
    x = 500.0 + sines(amplitudes)
    y = x.copy()
    y[..., 1] = -y[..., 1] + 40.0  # where the mirror plane lies does not matter
    mirror = as_dict(x, y)["mirror"]
    assert mirror["pearson"] == pytest.approx((v[0] - v[1] + v[2]) / v.sum(), rel=1e-12)
    assert mirror["reflected"]["y"] == pytest.approx(1.0, rel=1e-12)
    assert mirror["reflected"]["x"] == pytest.approx((-v[0] - v[1] + v[2]) / v.sum(), rel=1e-12)
    assert mirror["reflected"]["z"] == pytest.approx((v[0] - v[1] - v[2]) / v.sum(), rel=1e-12)
    assert mirror["best_axis"] == "y"
    assert mirror["suspected"] is True


def test_a_faithful_candidate_suggests_no_mirror() -> None:
    x = sines((30.0, 60.0, 20.0))
    mirror = as_dict(x, x + 1.0)["mirror"]
    assert mirror["best_axis"] is None
    assert mirror["suspected"] is False


def test_opposite_curves_have_a_complex_cmc() -> None:
    """Y = -X, X_a = A sin over full periods: W = Σ (2x)² / (2F) = A², T = (2 Σ x²) / (2F - 1)
    = F A² / (2F - 1), so W / T = (2F - 1) / F > 1 and the CMC is not a real number."""
    x = sines((80.0, 40.0, 10.0))
    found = as_dict(x, -x)
    assert (2 * F - 1) / F > 1.0
    marker = found["per_marker"][0]
    assert marker["cmc"] is None
    for name in AXES:
        assert marker["per_axis"][name]["cmc"] is None
        assert marker["undefined"][f"per_axis.{name}.cmc"] == COMPLEX
    assert found["pooled"]["cmc"] is None
    assert found["pooled"]["cmc_undefined_channels"] == 3
    assert "pooled.cmc" in found["undefined"]
    assert found["pooled"]["pearson"] == pytest.approx(-1.0, rel=1e-12)


def test_cmc_with_gaps_follows_the_formula_cycle_by_cycle() -> None:
    """Frames missing in some cycles: F_g counts the frames kept, as in a plain loop here."""
    rng = np.random.default_rng(7)
    x = 100.0 + sines((50.0, 20.0, 5.0), cycles=3) + rng.normal(0, 2.0, (3, F, 1, 3))
    y = 0.9 * x + 3.0 + rng.normal(0, 2.0, x.shape)
    y[0, 10:30] = np.nan
    x[2, 50:55] = np.nan
    found = as_dict(x, y)
    present = np.isfinite(x).all(axis=-1) & np.isfinite(y).all(axis=-1)
    for a, name in enumerate(AXES):
        between = total = dof_between = dof_total = 0.0
        for g in range(3):
            kept = [f for f in range(F) if present[g, f, 0]]
            values = [(x[g, f, 0, a], y[g, f, 0, a]) for f in kept]
            cycle_mean = sum(p + q for p, q in values) / (2 * len(values))
            for p, q in values:
                frame_mean = (p + q) / 2
                between += (p - frame_mean) ** 2 + (q - frame_mean) ** 2
                total += (p - cycle_mean) ** 2 + (q - cycle_mean) ** 2
            dof_between += len(values) * (2 - 1)
            dof_total += 2 * len(values) - 1
        expected = math.sqrt(1.0 - (between / dof_between) / (total / dof_total))
        assert found["per_marker"][0]["per_axis"][name]["cmc"] == pytest.approx(expected, rel=1e-10)
    assert found["samples"] == 3 * F - 20 - 5


# --- weights ---------------------------------------------------------------------------------


def noisy_pair(markers: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = 2.0 * np.pi * np.arange(F) / F
    centre = rng.uniform(-1000, 1000, (1, 1, markers, 3))
    amplitude = rng.uniform(10, 200, (1, 1, markers, 3))
    phase = rng.uniform(0, 2 * np.pi, (4, 1, markers, 3))
    x = centre + amplitude * np.sin(t[None, :, None, None] + phase)
    y = 1.05 * x + rng.normal(0, 3.0, x.shape)
    x[1, 20:40, 0] = np.nan
    y[3, 70:90, 2] = np.nan
    return x, y


def test_weight_zero_on_a_marker_is_the_same_as_dropping_it() -> None:
    x, y = noisy_pair(4, seed=1)
    weighted = as_dict(x, y, weights=np.array([1.0, 0.0, 2.0, 0.5]))
    keep = [0, 2, 3]
    dropped = as_dict(x[:, :, keep], y[:, :, keep], weights=np.array([1.0, 2.0, 0.5]))
    assert_close(weighted["pooled"], dropped["pooled"])
    assert_close(weighted["per_axis"], dropped["per_axis"])
    assert_close(weighted["mirror"], dropped["mirror"])


def test_equal_weights_are_the_same_as_none() -> None:
    x, y = noisy_pair(4, seed=2)
    assert_close(as_dict(x, y, weights=np.full(4, 2.5)), as_dict(x, y))


def test_weights_scale_a_markers_share_of_the_pooled_mse() -> None:
    """Two markers, MSE 1 and 4 mm² (constant offsets 1 and 2 mm), weights 3 and 1:
    Σ w E / Σ w V = (3 · 1 + 1 · 4) / (3 + 1) = 7/4 mm²."""
    x = np.concatenate([sines((80.0, 40.0, 10.0)), sines((20.0, 30.0, 40.0))], axis=2)
    y = x.copy()
    y[:, :, 0] += 1.0
    y[:, :, 1] += 2.0
    found = as_dict(x, y, weights=np.array([3.0, 1.0]))
    assert found["pooled"]["mse"] == pytest.approx(7.0 / 4.0, rel=1e-12)
    assert found["pooled"]["mae"] == pytest.approx((3.0 * 1 + 1.0 * 2) / 4.0, rel=1e-12)


def test_invalid_weights_are_refused() -> None:
    x = sines((1.0, 2.0, 3.0), markers=2)
    for weights in (np.array([1.0]), np.array([1.0, -1.0]), np.array([1.0, np.nan])):
        with pytest.raises(ValueError):
            waveform_indicators(x, x, ["a", "b"], weights)


# --- the paper's indicators, as compare() computes them --------------------------------------


def test_pearson_and_mse_equal_compare_on_the_flattened_recordings() -> None:
    markers = 5
    x, y = noisy_pair(markers, seed=3)
    x[0, 5, 4] = np.nan  # a single missing sample, one side only
    labels = [f"M{j}" for j in range(markers)]
    found = as_dict(x, y, labels=labels)
    g, f = x.shape[:2]
    result = compare(
        recording(x.reshape(g * f, markers, 3), labels),
        recording(y.reshape(g * f, markers, 3), labels),
    ).to_dict()
    assert found["pooled"]["pearson"] == pytest.approx(result["indicators"]["pearson"], rel=1e-10)
    assert found["pooled"]["mse"] == pytest.approx(result["indicators"]["mse"], rel=1e-10)
    assert found["pooled"]["rmse"] == pytest.approx(result["indicators"]["rmse"], rel=1e-10)
    for name in AXES:
        ours, theirs = found["per_axis"][name], result["per_axis"][name]
        assert ours["pearson"] == pytest.approx(theirs["pearson"], rel=1e-10)
        assert ours["mse"] == pytest.approx(theirs["mse"], rel=1e-10)
    for ours, theirs in zip(found["per_marker"], result["per_marker"], strict=True):
        assert ours["samples"] == theirs["frames"]
        assert ours["pearson"] == pytest.approx(theirs["pearson"], rel=1e-10)
        assert ours["mse"] == pytest.approx(theirs["mse"], rel=1e-10)
    assert found["samples"] == sum(m["frames"] for m in result["per_marker"])


def test_pooled_only_matches_the_full_computation_on_one_cycle() -> None:
    x, y = noisy_pair(3, seed=4)
    weights = np.array([1.0, 2.0, 0.0])
    full = as_dict(x[1:2], y[1:2], weights=weights)["pooled"]
    quick = pooled_only(x[1], y[1], weights)
    for key in ("pearson", "mse", "rmse", "mae"):
        assert quick[key] == pytest.approx(full[key], rel=1e-10)
    assert quick["samples"] == F * 3 - 20
    assert "undefined" not in quick


# --- undefined values ------------------------------------------------------------------------


def test_a_marker_never_present_in_both_is_none_with_reasons() -> None:
    x = np.concatenate([sines((80.0, 40.0, 10.0)), sines((20.0, 30.0, 40.0))], axis=2)
    y = x + 1.0
    y[:, :, 1] = np.nan
    found = as_dict(x, y)
    ghost = found["per_marker"][1]
    assert ghost["samples"] == 0
    assert ghost["pearson"] is None and ghost["cmc"] is None and ghost["mse"] is None
    assert ghost["undefined"]["pearson"] == NO_SAMPLES
    assert ghost["undefined"]["per_axis.z.linear_fit.a1"] == NO_SAMPLES
    # The pooled numbers are those of the other marker alone.
    assert found["pooled"]["rmse"] == pytest.approx(1.0, rel=1e-12)
    assert found["pooled"]["cmc_undefined_channels"] == 3


def test_a_reference_axis_that_never_moves_leaves_fit_and_range_undefined() -> None:
    x = 300.0 + sines((80.0, 40.0, 10.0))
    x[..., 2] = 1234.5  # z never moves
    y = x + 2.0
    found = as_dict(x, y)
    marker = found["per_marker"][0]
    z = marker["per_axis"]["z"]
    assert z["rmse_pct_rom"] is None and z["linear_fit"]["a1"] is None and z["pearson"] is None
    assert "range of motion 0" in marker["undefined"]["per_axis.z.rmse_pct_rom"]
    assert "never moves along z" in marker["undefined"]["per_axis.z.linear_fit.a1"]
    # Both flat and 2 mm apart: W = 2²/2 = 2, T = F · 2 / (2F - 1): the ratio exceeds 1.
    assert marker["undefined"]["per_axis.z.cmc"] == COMPLEX
    # The marker's fit is the mean over x and y only.
    xy = [marker["per_axis"][name]["linear_fit"]["a0"] for name in ("x", "y")]
    assert marker["linear_fit"]["a0"] == pytest.approx(sum(xy) / 2, rel=1e-9)
    assert marker["rmse"] == pytest.approx(2.0, rel=1e-12)


def test_no_frames_at_all_leaves_everything_undefined() -> None:
    empty = np.zeros((1, 0, 2, 3))
    found = as_dict(empty, empty)
    assert found["samples"] == 0
    assert found["pooled"]["pearson"] is None and found["pooled"]["cmc"] is None
    assert found["mirror"] == {
        "pearson": None,
        "reflected": {"x": None, "y": None, "z": None},
        "best_axis": None,
        "suspected": False,
    }
    assert found["undefined"]["pooled.mse"] == "no counted sample on a marker with weight > 0"
    assert found["per_marker"][0]["undefined"]["mse"] == NO_SAMPLES
    assert (
        pooled_only(empty[0], empty[0])["undefined"]["pearson"]
        == found["undefined"]["pooled.pearson"]
    )


def test_a_long_recording_agrees_with_compare_and_a_direct_range() -> None:
    """3000 frames x 20 markers, gaps in both: summed in several blocks of frames."""
    rng = np.random.default_rng(5)
    frames, markers = 3000, 20
    t = np.linspace(0.0, 6.0 * np.pi, frames)[:, None, None]
    x = rng.uniform(-1500, 1500, (1, markers, 3)) + rng.uniform(20, 300, (1, markers, 3)) * np.sin(
        t + rng.uniform(0, 6, (1, markers, 3))
    )
    y = x + rng.normal(0.0, 2.0, x.shape) + 1.5
    x[100:400, 3] = np.nan
    y[2500:2990, 7] = np.nan
    labels = [f"M{j}" for j in range(markers)]
    found = as_dict(x[None], y[None], labels=labels)
    result = compare(recording(x, labels), recording(y, labels)).to_dict()
    assert found["pooled"]["pearson"] == pytest.approx(result["indicators"]["pearson"], rel=1e-10)
    assert found["pooled"]["mse"] == pytest.approx(result["indicators"]["mse"], rel=1e-10)
    present = (np.isfinite(x).all(axis=-1) & np.isfinite(y).all(axis=-1))[:, :, None]
    counted = np.where(present, x, np.nan)
    rom = np.nanmax(counted, axis=0) - np.nanmin(counted, axis=0)  # (markers, 3)
    error = np.where(present, x - y, np.nan)
    rmse = np.sqrt(np.nanmean(error**2, axis=0))
    mae = np.nanmean(np.abs(error), axis=0)
    for j, marker in enumerate(found["per_marker"]):
        for a, name in enumerate(AXES):
            axis = marker["per_axis"][name]
            assert axis["rmse_pct_rom"] == pytest.approx(100 * rmse[j, a] / rom[j, a], rel=1e-9)
            assert axis["mae"] == pytest.approx(mae[j, a], rel=1e-9)
    for j in (3, 7, 11):
        keep = present[:, j, 0]
        for a, name in enumerate(AXES):
            slope, intercept = np.polyfit(x[keep, j, a], y[keep, j, a], 1)
            r = np.corrcoef(x[keep, j, a], y[keep, j, a])[0, 1]
            fit = found["per_marker"][j]["per_axis"][name]["linear_fit"]
            assert fit["a1"] == pytest.approx(slope, rel=1e-9)
            assert fit["a0"] == pytest.approx(intercept, rel=1e-6, abs=1e-6)
            assert fit["r2"] == pytest.approx(r * r, rel=1e-9)
