"""The indicators against a plain loop, analytic values and invariances, on synthetic recordings."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
from typing import Any

import numpy as np
import pytest

from services.c3d.recording import FileInfo, Recording, SetAsidePoint
from services.indicators import (
    ComparisonResult,
    NoCommonMarkers,
    NoOverlappingSamples,
    NothingToCompare,
    compare,
)

# Every test here, on each engine of the kernel (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("each_kernel_engine")

AXES = ("x", "y", "z")


def recording(
    positions_mm: np.ndarray,
    labels: list[str] | tuple[str, ...],
    *,
    rate_hz: float = 100.0,
    set_aside: tuple[SetAsidePoint, ...] = (),
) -> Recording:
    return Recording(
        positions_mm=positions_mm,
        labels=tuple(labels),
        match_keys=tuple(label.casefold() for label in labels),
        rate_hz=rate_hz,
        first_frame=1,
        units="mm",
        set_aside=set_aside,
        info=FileInfo(processor="intel", storage="float"),
    )


def moving(rng: np.random.Generator, frames: int, markers: int) -> np.ndarray:
    """Smooth trajectories around different centres, (frames, markers, 3) mm."""
    t = np.linspace(0.0, 4.0 * np.pi, frames)[:, None, None]
    centre = rng.uniform(-1500.0, 1500.0, (1, markers, 3))
    amplitude = rng.uniform(20.0, 300.0, (1, markers, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, (1, markers, 3))
    return centre + amplitude * np.sin(t + phase) + rng.normal(0.0, 1.0, (frames, markers, 3))


# --- the reference: a deliberately plain loop over the definitions ---------------------------


def plain_loop(x: Recording, y: Recording) -> dict[str, Any]:
    """Every indicator one sample at a time, straight from the definitions; None where undefined."""
    X, Y = x.positions_mm.tolist(), y.positions_mm.tolist()
    n = min(len(X), len(Y))
    pairs = [(i, y.match_keys.index(k)) for i, k in enumerate(x.match_keys) if k in y.match_keys]

    def r_of(xy: float, xx: float, yy: float) -> float | None:
        return None if xx == 0.0 or yy == 0.0 else xy / math.sqrt(xx * yy)

    pooled = {"e": 0.0, "xy": 0.0, "xx": 0.0, "yy": 0.0}
    per_axis = [{"e": 0.0, "xy": 0.0, "xx": 0.0, "yy": 0.0} for _ in AXES]
    samples = 0
    markers = []
    for i, j in pairs:
        frames = []
        for f in range(n):
            if all(math.isfinite(v) for v in X[f][i] + Y[f][j]):
                frames.append(f)
        samples += len(frames)
        marker = {"e": 0.0, "xy": 0.0, "xx": 0.0, "yy": 0.0}
        axes = []
        for a in range(3):
            e = xy = xx = yy = 0.0
            if frames:
                mean_x = sum(X[f][i][a] for f in frames) / len(frames)
                mean_y = sum(Y[f][j][a] for f in frames) / len(frames)
                for f in frames:
                    dx = X[f][i][a] - mean_x
                    dy = Y[f][j][a] - mean_y
                    e += (X[f][i][a] - Y[f][j][a]) ** 2
                    xy += dx * dy
                    xx += dx * dx
                    yy += dy * dy
            for total in (marker, per_axis[a], pooled):
                total["e"] += e
                total["xy"] += xy
                total["xx"] += xx
                total["yy"] += yy
            axes.append({"pearson": r_of(xy, xx, yy), "mse": e / len(frames) if frames else None})
        mse = marker["e"] / (3 * len(frames)) if frames else None
        markers.append(
            {
                "label": x.labels[i],
                "frames": len(frames),
                "pearson": r_of(marker["xy"], marker["xx"], marker["yy"]),
                "mse": mse,
                "rmse": None if mse is None else math.sqrt(mse),
                "per_axis": dict(zip(AXES, axes, strict=True)),
            }
        )
    mse = pooled["e"] / (3 * samples)
    return {
        "indicators": {
            "pearson": r_of(pooled["xy"], pooled["xx"], pooled["yy"]),
            "mse": mse,
            "rmse": math.sqrt(mse),
        },
        "per_axis": {
            name: {
                "pearson": r_of(t["xy"], t["xx"], t["yy"]),
                "mse": t["e"] / samples,
                "rmse": math.sqrt(t["e"] / samples),
            }
            for name, t in zip(AXES, per_axis, strict=True)
        },
        "per_marker": markers,
        "coverage": samples / (n * len(pairs)),
        "frames_compared": n,
        "markers_compared": len(pairs),
    }


def assert_same_numbers(actual: Any, expected: Any, path: str = "") -> None:
    """Equal structure; floats to 1e-9 relative (1e-12 absolute where the value is 0)."""
    if isinstance(expected, dict):
        for key, value in expected.items():
            assert key in actual, f"{path}.{key} missing"
            assert_same_numbers(actual[key], value, f"{path}.{key}")
    elif isinstance(expected, list):
        assert len(actual) == len(expected), path
        for k, (a, e) in enumerate(zip(actual, expected, strict=True)):
            assert_same_numbers(a, e, f"{path}[{k}]")
    elif expected is None or isinstance(expected, str | bool | int):
        assert actual == expected, path
    else:
        assert actual is not None, path
        assert actual == pytest.approx(expected, rel=1e-9, abs=1e-12), path


@pytest.fixture
def gappy_pair() -> tuple[Recording, Recording]:
    """Different frame counts, shuffled candidate columns, markers unmatched on both sides."""
    rng = np.random.default_rng(7)
    labels = [f"M{k:02d}" for k in range(12)]
    x = moving(rng, 240, 12)
    y = x[:200] + rng.normal(0.0, 4.0, (200, 12, 3))
    y[:, 3] = -y[:, 3]  # one marker moving against its reference
    y[:, 5] = 1e5 + 1e-3 * rng.normal(size=(200, 3))  # barely moves, far from the origin
    x[:, 5] = 1e5 + 1e-3 * rng.normal(size=(240, 3))
    for arr in (x, y):
        frames = arr.shape[0]
        arr[rng.random((frames, 12)) < 0.05] = np.nan  # whole samples missing
        gap = rng.integers(0, frames - 30)
        arr[gap : gap + 25, rng.integers(0, 12)] = np.nan  # an occlusion
        arr[rng.random((frames, 12, 3)) < 0.01] = np.nan  # single coordinates
    x[10, 0, 1] = np.inf
    y[20, 1, 2] = -np.inf
    ref_labels = [*labels, "ONLY_REF"]
    x = np.concatenate([x, rng.normal(size=(240, 1, 3))], axis=1)
    order = rng.permutation(12)
    cand = np.concatenate([y[:, order], rng.normal(size=(200, 2, 3))], axis=1)
    cand_labels = [labels[k].lower() for k in order] + ["ONLY_CAND", "other"]
    return recording(x, ref_labels), recording(cand, cand_labels, rate_hz=120.0)


def test_compare_equals_a_plain_loop_over_the_definitions(
    gappy_pair: tuple[Recording, Recording],
) -> None:
    reference, candidate = gappy_pair
    result = compare(reference, candidate).to_dict()
    assert_same_numbers(result, plain_loop(reference, candidate))
    assert result["unmatched"] == {"reference": ["ONLY_REF"], "candidate": ["ONLY_CAND", "other"]}
    assert result["per_marker"][3]["pearson"] < 0


def test_non_contiguous_positions_give_the_same_result(
    gappy_pair: tuple[Recording, Recording],
) -> None:
    reference, candidate = gappy_pair
    expected = compare(reference, candidate).to_dict()
    fortran = dataclasses.replace(reference, positions_mm=np.asfortranarray(reference.positions_mm))
    padded = np.zeros((candidate.frames * 2, candidate.markers, 4))
    padded[::2, :, 1:] = candidate.positions_mm
    view = dataclasses.replace(candidate, positions_mm=padded[::2, :, 1:])
    assert not view.positions_mm.flags.c_contiguous
    assert compare(fortran, view).to_dict() == expected


# --- analytic values ------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["increase", "decrease", "alternating"])
@pytest.mark.parametrize(("k", "d"), [(4, 5.0), (20, 5.0), (4, 100.0), (20, 100.0)])
def test_shifting_k_of_n_frames_by_d_gives_mse_k_d2_over_n(k: int, d: float, mode: str) -> None:
    n = 600
    reference = recording(moving(np.random.default_rng(3), n, 10), [f"P{j}" for j in range(10)])
    frames = np.linspace(0, n - 1, k).round().astype(int)
    signs = {
        "increase": np.ones(k),
        "decrease": -np.ones(k),
        "alternating": np.where(np.arange(k) % 2 == 0, 1.0, -1.0),
    }[mode]
    shifted = reference.positions_mm.copy()
    shifted[frames] += (signs * d)[:, None, None]
    result = compare(reference, dataclasses.replace(reference, positions_mm=shifted))
    assert result.mse_mm2 == pytest.approx(k * d**2 / n, rel=1e-12)
    assert result.rmse_mm == pytest.approx(math.sqrt(k / n) * d, rel=1e-12)
    for axis in result.per_axis:
        assert axis.mse_mm2 == pytest.approx(k * d**2 / n, rel=1e-12)
    assert result.pearson is not None
    assert 0.99 < result.pearson < 1.0
    assert result.coverage == 1.0


# --- invariances ----------------------------------------------------------------------------


def test_a_recording_compared_with_an_identical_copy_is_identical() -> None:
    reference = recording(moving(np.random.default_rng(1), 300, 8), [f"P{j}" for j in range(8)])
    copy = dataclasses.replace(reference, positions_mm=reference.positions_mm * 1.0)
    result = compare(reference, copy)
    assert result.mse_mm2 == 0.0
    assert result.rmse_mm == 0.0
    assert result.pearson == pytest.approx(1.0, abs=1e-15)
    assert all(m.pearson == pytest.approx(1.0, abs=1e-15) for m in result.per_marker)
    assert all(m.mse_mm2 == 0.0 for m in result.per_marker)
    assert not result.anticorrelated
    assert result.warnings == ()


def test_the_order_of_markers_in_either_file_does_not_matter() -> None:
    rng = np.random.default_rng(2)
    labels = [f"P{j}" for j in range(9)]
    x = moving(rng, 300, 9)
    y = x + rng.normal(0.0, 3.0, x.shape)
    y[rng.random((300, 9)) < 0.05] = np.nan
    reference, candidate = recording(x, labels), recording(y, labels)
    expected = compare(reference, candidate).to_dict()

    order = rng.permutation(9)
    shuffled = recording(y[:, order], [labels[k] for k in order])
    assert compare(reference, shuffled).to_dict() == expected  # same sums, bit for bit

    # Reordering the reference reorders per_marker; the pooled sums only change rounding.
    reordered = compare(recording(x[:, order], [labels[k] for k in order]), candidate).to_dict()
    assert [m["label"] for m in reordered["per_marker"]] == [labels[k] for k in order]
    assert_same_numbers(reordered["indicators"], expected["indicators"])
    assert_same_numbers(reordered["per_axis"], expected["per_axis"])


def test_a_mirror_image_about_each_marker_mean_has_r_minus_one() -> None:
    x = moving(np.random.default_rng(4), 300, 6)
    mirrored = 2.0 * x.mean(axis=0, keepdims=True) - x
    labels = [f"P{j}" for j in range(6)]
    result = compare(recording(x, labels), recording(mirrored, labels))
    assert result.pearson == pytest.approx(-1.0, abs=1e-12)
    assert all(m.pearson == pytest.approx(-1.0, abs=1e-12) for m in result.per_marker)
    assert result.anticorrelated
    assert result.to_dict()["anticorrelated"] is True


# --- undefined indicators -------------------------------------------------------------------


def test_a_marker_that_never_moves_has_no_r_but_the_pooled_r_stays_defined() -> None:
    rng = np.random.default_rng(5)
    x = moving(rng, 300, 4)
    y = x + rng.normal(0.0, 2.0, x.shape)
    still = (123.456, -78.9, 1000.1)
    # Summed in order, 300 copies of these values do not divide back to the value:
    # the centred sums of a naive two-pass loop are rounding, not 0.
    assert any(math.fsum([v] * 300) / 300 != sum([v] * 300) / 300 for v in still)
    x[:, 2] = still
    labels = ["A", "B", "STILL", "D"]
    result = compare(recording(x, labels), recording(y, labels))
    marker = result.per_marker[2]
    assert marker.pearson is None
    assert marker.undefined["pearson"] == "the reference marker never moves (zero variance)"
    for axis in AXES:
        assert "never moves along" in marker.undefined[f"per_axis.{axis}.pearson"]
    assert marker.axis_pearson == (None, None, None)
    assert marker.mse_mm2 is not None and marker.frames == 300
    assert result.pearson is not None and 0.9 < result.pearson < 1.0
    assert result.undefined == {}
    entry = result.to_dict()["per_marker"][2]
    assert entry["pearson"] is None and "pearson" in entry["undefined"]
    assert "undefined" not in result.to_dict()["per_marker"][0]


def test_a_marker_never_present_in_both_at_once_counts_no_frame() -> None:
    rng = np.random.default_rng(6)
    x = moving(rng, 200, 3)
    y = x + rng.normal(0.0, 2.0, x.shape)
    x[0::2, 1] = np.nan
    y[1::2, 1] = np.nan
    labels = ["A", "ALTERNATE", "C"]
    result = compare(recording(x, labels), recording(y, labels))
    marker = result.per_marker[1]
    assert marker.frames == 0
    assert (marker.mse_mm2, marker.rmse_mm, marker.pearson) == (None, None, None)
    assert marker.undefined["mse"] == "no frame where the marker is present in both recordings"
    assert set(marker.undefined) >= {"pearson", "mse", "rmse", "per_axis.x.mse"}
    assert result.coverage == pytest.approx(2 / 3)
    assert any("ALTERNATE" in w for w in result.warnings)
    json.dumps(result.to_dict(), allow_nan=False)


def test_no_moving_marker_at_all_leaves_pooled_r_undefined_with_a_reason() -> None:
    x = np.broadcast_to(np.array([1.5, 2.5, 3.5]), (50, 2, 3)).copy()
    y = x + np.random.default_rng(8).normal(0.0, 1.0, x.shape)
    result = compare(recording(x, ["A", "B"]), recording(y, ["A", "B"]))
    assert result.pearson is None
    assert result.undefined["pearson"] == "no reference marker moves (zero variance)"
    assert result.per_axis[0].pearson is None and "per_axis.x.pearson" in result.undefined
    assert result.mse_mm2 is not None
    assert result.to_dict()["undefined"] == dict(result.undefined)


def test_sums_that_overflow_float64_are_none_never_inf() -> None:
    x = moving(np.random.default_rng(9), 40, 2)
    y = x.copy()
    x[:, 1] *= 1e160
    result = compare(recording(x, ["A", "HUGE"]), recording(y, ["A", "HUGE"]))
    assert result.per_marker[1].mse_mm2 is None
    assert result.mse_mm2 is None and "mse" in result.undefined
    assert result.per_marker[0].mse_mm2 == 0.0
    json.dumps(result.to_dict(), allow_nan=False)


# --- nothing to compare ---------------------------------------------------------------------


def test_recordings_without_a_common_label_raise_no_common_markers() -> None:
    x = moving(np.random.default_rng(10), 20, 3)
    with pytest.raises(NoCommonMarkers) as caught:
        compare(recording(x, ["A", "B", "C"]), recording(x[:, :2], ["D", "E"]))
    assert isinstance(caught.value, NothingToCompare)
    assert caught.value.code == "no_common_markers"
    assert "3 markers" in caught.value.message and "candidate 2" in caught.value.message
    assert pickle.loads(pickle.dumps(caught.value)).message == caught.value.message


def test_common_labels_without_a_common_valid_sample_raise_no_overlapping_samples() -> None:
    x = moving(np.random.default_rng(11), 20, 2)
    missing = np.full_like(x, np.nan)
    with pytest.raises(NoOverlappingSamples) as caught:
        compare(recording(x, ["A", "B"]), recording(missing, ["A", "B"]))
    assert caught.value.code == "no_overlapping_samples"
    assert "20 frames" in caught.value.message
    with pytest.raises(NoOverlappingSamples, match="no frames"):
        compare(recording(x, ["A", "B"]), recording(x[:0], ["A", "B"]))


# --- the JSON form --------------------------------------------------------------------------


def test_to_dict_is_strict_json_with_the_documented_shape(
    gappy_pair: tuple[Recording, Recording],
) -> None:
    reference, candidate = gappy_pair
    reference = dataclasses.replace(reference, set_aside=(SetAsidePoint("LKneeAngles", "angle"),))
    result = compare(reference, candidate)
    assert isinstance(result, ComparisonResult)
    document = json.loads(json.dumps(result.to_dict(), allow_nan=False))
    assert document["schema_version"] == 1
    assert set(document) >= {
        "indicators", "frames_compared", "markers_compared", "coverage", "per_axis",
        "per_marker", "unmatched", "set_aside", "warnings", "anticorrelated",
        "reference", "candidate",
    }  # fmt: skip
    assert set(document["indicators"]) == {"pearson", "mse", "rmse"}
    assert set(document["per_axis"]) == set(AXES)
    assert set(document["per_marker"][0]) >= {"label", "pearson", "mse", "rmse", "frames"}
    assert set(document["per_marker"][0]["per_axis"]["z"]) == {"pearson", "mse"}
    assert document["set_aside"] == {
        "reference": [{"label": "LKneeAngles", "reason": "angle"}],
        "candidate": [],
    }
    assert document["reference"] == {"frames": 240, "rate_hz": 100.0, "markers": 13}
    assert document["candidate"] == {"frames": 200, "rate_hz": 120.0, "markers": 14}
    assert document["frames_compared"] == 200 and document["markers_compared"] == 12
    rates, frames = document["warnings"][:2]
    assert "index by index" in rates
    assert "last 40 frames of the reference" in frames


def test_low_coverage_is_a_warning() -> None:
    x = moving(np.random.default_rng(12), 100, 2)
    y = x.copy()
    y[:70] = np.nan
    result = compare(recording(x, ["A", "B"]), recording(y, ["A", "B"]))
    assert result.coverage == pytest.approx(0.3)
    assert any("30%" in w for w in result.warnings)


def test_reading_warnings_of_either_recording_are_carried_into_the_result() -> None:
    reference = recording(moving(np.random.default_rng(4), 50, 2), ["A", "B"])
    reference = dataclasses.replace(reference, warnings=("POINT:UNITS is empty",))
    candidate = dataclasses.replace(reference, warnings=("read leniently",))
    assert compare(reference, candidate).warnings == (
        "reference: POINT:UNITS is empty",
        "candidate: read leniently",
    )
