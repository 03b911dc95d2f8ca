"""The result's pieces on their own: the kernel's new sums, rounding, reasons and curves."""

from __future__ import annotations

import gzip
import json
from pathlib import Path
from typing import Final

import numpy as np
import pytest

from services.analysis.measures import (
    COMPLEX,
    NO_SAMPLES,
    NO_WEIGHTED_SAMPLES,
    ONE_SAMPLE,
    OVERFLOW,
    describe,
    stack_sums,
    waveform_indicators,
)
from services.analysis.pipeline import analyse_with_curves
from services.c3d.labels import match_keys
from services.c3d.recording import Recording
from services.indicators import compare
from services.indicators.breakdown import NO_FRAMES
from services.indicators.kernel import marker_sums
from services.options import parse_options
from services.results.curves import Curves, CurvesFormatError
from services.results.legacy import ComparisonResultV1, legacy_curves, read_result, reason_of
from services.results.model import REASON_TEXT, ComparisonResult, DtwAlignment, Reason
from services.results.rounding import significant
from services.synth.rowing import synth_rowing


def _pair(seed: int, cycles: int, frames: int, markers: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.uniform(-900, 900, (1, 1, markers, 3)) + rng.normal(0, 40, (cycles, frames, markers, 3))
    y = 1.1 * x + rng.normal(3, 5, x.shape)
    x[0, 3:9, 1] = np.nan  # a gap in one cycle
    y[-1, 10:12, 2, 0] = np.inf
    return x, y


def test_the_kernels_per_cycle_sums_are_each_cycles_own_two_pass_sums() -> None:
    x, y = _pair(1, cycles=4, frames=30, markers=3)
    sums = stack_sums(x, y)
    for g in range(4):
        ok = np.isfinite(x[g]).all(axis=-1) & np.isfinite(y[g]).all(axis=-1)  # (F, M)
        for m in range(3):
            xs, ys = x[g][ok[:, m], m], y[g][ok[:, m], m]  # (n, 3)
            assert sums.cycle_counts[g, m] == len(xs)
            dx, dy = xs - xs.mean(axis=0), ys - ys.mean(axis=0)
            expected = [
                ((xs - ys) ** 2).sum(axis=0),
                np.abs(xs - ys).sum(axis=0),
                (dx * dy).sum(axis=0),
                (dx * dx).sum(axis=0),
                (dy * dy).sum(axis=0),
            ]
            for k, want in enumerate(expected):
                assert sums.cycle_sums_mm2[k, g, m] == pytest.approx(want, rel=1e-12), (g, m, k)
            assert sums.cycle_means_mm[g, m, :3] == pytest.approx(xs.mean(axis=0), rel=1e-12)
    # The whole-run sums beside them: the range of the reference and Σ|x - y|.
    ok = np.isfinite(x).all(axis=-1) & np.isfinite(y).all(axis=-1)
    for m in range(3):
        xs, ys = x[ok[..., m], m], y[ok[..., m], m]
        assert sums.rom_mm[m] == pytest.approx(xs.max(axis=0) - xs.min(axis=0), rel=1e-15)
        assert sums.abs_diff_mm[m] == pytest.approx(np.abs(xs - ys).sum(axis=0), rel=1e-12)


def test_one_cycle_leaves_the_papers_sums_as_they_were() -> None:
    x, y = _pair(2, cycles=1, frames=200, markers=4)
    columns = np.arange(4, dtype=np.uintp)
    one = marker_sums(x[0], y[0], columns, columns, 200)
    split = marker_sums(x[0], y[0], columns, columns, 200, cycles=5)
    # Cutting into cycles adds per-cycle sums and changes no bit of the whole-run ones.
    assert np.array_equal(one.sums_mm2, split.sums_mm2)
    assert np.array_equal(one.counts, split.counts)
    assert np.array_equal(one.cycle_sums_mm2[2:, 0], one.sums_mm2[1:])
    with pytest.raises(ValueError, match="equal cycles"):
        marker_sums(x[0], y[0], columns, columns, 200, cycles=3)


def test_significant_is_decimal_rounding_to_12_digits() -> None:
    rng = np.random.default_rng(3)
    values = rng.normal(0, 1, 20000) * 10.0 ** rng.integers(-30, 30, 20000)
    values[:4] = [0.0, -0.0, 1.0, 123456789012345.0]
    rounded = significant(values)
    assert rounded == [float(f"{v:.12g}") for v in values]
    assert significant(np.array([np.nan, np.inf, -np.inf, 2.5])) == [None, None, None, 2.5]
    # Every length, below and above the one where it stops formatting each number.
    for n in range(1, 70):
        chunk = values[n : 2 * n]
        assert significant(chunk) == [float(f"{v:.12g}") for v in chunk]


@pytest.mark.parametrize(
    ("prose", "reason"),
    [
        (NO_SAMPLES, Reason.NO_SAMPLES),
        (NO_FRAMES, Reason.NO_SAMPLES),
        (NO_WEIGHTED_SAMPLES, Reason.NO_SAMPLES),
        (ONE_SAMPLE, Reason.ONE_SAMPLE),
        ("only 1 frame counts: a correlation needs at least 2", Reason.ONE_SAMPLE),
        (COMPLEX, Reason.COMPLEX),
        (OVERFLOW, Reason.OVERFLOW),
        ("the reference marker never moves along z (zero variance): no fit",
         Reason.REFERENCE_STILL),
        ("the candidate marker never moves (zero variance)", Reason.CANDIDATE_STILL),
        ("no reference marker moves (zero variance)", Reason.REFERENCE_STILL),
        ("no marker moves along y in either recording (zero variance)", Reason.BOTH_STILL),
        ("neither recording's marker moves (zero variance)", Reason.BOTH_STILL),
        ("the reference marker does not move along x (range of motion 0)", Reason.NO_RANGE),
        ("neither recording varies within a cycle along x (zero total variance)",
         Reason.NO_CYCLE_VARIANCE),
        ("undefined on every axis of the marker (see per_axis)", Reason.NONE_DEFINED),
    ],
)  # fmt: skip
def test_every_schema_1_sentence_reads_as_its_code(prose: str, reason: Reason) -> None:
    assert reason_of(prose) is reason


@pytest.mark.parametrize("reason", list(Reason))
def test_each_code_has_its_sentence_and_reads_back_from_the_engines_prose(reason: Reason) -> None:
    assert REASON_TEXT[reason] == reason.text
    for path, pooled in (("cmc", False), ("per_axis.y.linear_fit.r2", False), ("pooled.mse", True)):
        if reason is Reason.NO_CYCLE_VARIANCE and pooled:
            continue  # a channel's reason only
        assert reason_of(describe(reason, path, pooled=pooled)) is reason, (reason, path)


def test_curves_round_trip_as_float32_and_refuse_other_bytes() -> None:
    rng = np.random.default_rng(4)
    ref = rng.normal(0, 500, (101, 3, 3))
    ref[7, 1] = np.nan
    curves = Curves(("A", "B", "C"), ref, ref + 1.0, np.array([[0, 0], [1, 0], [2, 1]]))
    back = Curves.from_bytes(curves.to_bytes())
    assert back.labels == ("A", "B", "C") and back.info().mean_cycle and back.info().dtw_path
    assert back.mean_cycle_reference is not None and back.mean_cycle_reference.dtype == np.float32
    assert np.allclose(back.mean_cycle_reference, ref, atol=1e-3 * 5, equal_nan=True)
    served = json.loads(json.dumps(back.to_json(), allow_nan=False))
    assert served["mean_cycle"]["reference"]["B"][7] == [None, None, None]
    assert served["dtw_path"] == {"reference_frames": [0, 1, 2], "candidate_frames": [0, 0, 1]}
    with pytest.raises(CurvesFormatError):
        Curves.from_bytes(b"not a zip")


@pytest.mark.parametrize("shape", [(3, 101), (3, 101, 3)])
def test_the_spm_statistic_rides_in_the_curves_and_older_blobs_still_read(
    shape: tuple[int, ...],
) -> None:
    rng = np.random.default_rng(6)
    statistic = rng.gamma(2.0, 5.0, shape)
    statistic[1] = np.nan  # a marker without a test
    mean = rng.normal(0, 500, (101, 3, 3))
    curves = Curves(("A", "B", "C"), mean, mean + 1.0, spm_statistic=statistic)
    back = Curves.from_bytes(curves.to_bytes())
    assert back.info().spm_statistic and back.spm_statistic is not None
    assert back.spm_statistic.dtype == np.float32 and back.spm_statistic.shape == shape
    served = json.loads(json.dumps(back.to_json(), allow_nan=False))["spm_statistic"]
    assert served["statistic"] == ("T2" if len(shape) == 2 else "t")
    assert served["points"] == 101 and list(served["markers"]) == ["A", "B", "C"]
    assert np.allclose(np.array(served["markers"]["C"], dtype=float), statistic[2], atol=1e-4)
    assert all(v is None for v in np.array(served["markers"]["B"], dtype=object).ravel())
    # A blob written before the key existed (format 1 all the same) reads without it.
    older = Curves(("A", "B", "C"), mean, mean + 1.0)
    read = Curves.from_bytes(older.to_bytes())
    assert read.spm_statistic is None and read.to_json()["spm_statistic"] is None
    assert not read.info().spm_statistic


def test_the_model_yields_a_json_schema_field_by_field() -> None:
    schema = ComparisonResult.model_json_schema()
    assert schema["properties"]["schema_version"]["const"] == 2
    marker = schema["$defs"]["MarkerResult"]["properties"]
    assert {"label", "frames", "pearson", "per_axis", "undefined"} <= marker.keys()
    assert set(schema["$defs"]["Reason"]["enum"]) == {r.value for r in Reason}


def test_the_papers_numbers_and_the_fuller_ones_are_one_computation() -> None:
    """compare() and the fuller indicators read the same kernel's sums: equal to the last bit."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        m, f = int(rng.integers(1, 60)), int(rng.integers(2, 700))
        x = rng.uniform(-1500, 1500, (1, m, 3)) + rng.normal(0, 50, (f, m, 3))
        y = x + rng.normal(0, 5, x.shape)
        x[rng.random(x.shape[:2]) < 0.05] = np.nan
        labels = tuple(f"M{i}" for i in range(m))
        paper = compare(_recording(x, labels), _recording(y, labels))
        fuller = waveform_indicators(x[None], y[None], labels)
        assert (paper.pearson, paper.mse_mm2, paper.rmse_mm) == fuller.pooled[:3]
        for axis, level in zip(paper.per_axis, fuller.per_axis, strict=True):
            assert (axis.pearson, axis.mse_mm2, axis.rmse_mm) == level[:3]
        for marker, entry in zip(paper.per_marker, fuller.per_marker, strict=True):
            assert (marker.pearson, marker.mse_mm2, marker.rmse_mm) == entry.indicators[:3]
            assert marker.axis_pearson == tuple(level.pearson for level in entry.per_axis)
            assert marker.frames == entry.samples


def _recording(positions: np.ndarray, labels: tuple[str, ...]) -> Recording:
    return Recording(
        positions_mm=positions,
        labels=labels,
        match_keys=tuple(label.lower() for label in labels),
        rate_hz=100.0,
        first_frame=1,
        units="mm",
    )


def test_a_dtw_comparison_keeps_its_whole_path_in_the_curves_not_in_the_result() -> None:
    def rower(**kwargs: float) -> Recording:
        synth = synth_rowing(strokes=4, rate_hz=100.0, noise_mm=0.5, seed=1, **kwargs)
        return Recording(
            positions_mm=synth.positions_mm,
            labels=synth.labels,
            match_keys=match_keys(synth.labels),
            rate_hz=synth.rate_hz,
            first_frame=1,
            units="mm",
        )

    reference, slower = rower(), rower(stroke_rate_spm=24.0)
    analysed = analyse_with_curves(reference, slower, parse_options({"time": {"mode": "dtw"}}))
    time = analysed.result.alignment.time
    assert isinstance(time, DtwAlignment)
    assert analysed.result.curves is not None and analysed.result.curves.dtw_path
    assert analysed.curves is not None and analysed.curves.dtw_path is not None
    path = analysed.curves.dtw_path
    assert path.shape == (time.path.length, 2)
    assert path[0].tolist() == time.path.start and path[-1].tolist() == time.path.end
    assert path[-1].tolist() == [reference.frames - 1, slower.frames - 1]
    steps = np.diff(path, axis=0)
    assert ((steps >= 0) & (steps <= 1)).all() and (steps.sum(axis=1) >= 1).all()
    assert "reference_frames" not in analysed.result.to_json().decode()


def _rower(seed: int, **kwargs: float) -> Recording:
    synth = synth_rowing(strokes=4, rate_hz=100.0, noise_mm=0.5, seed=seed, **kwargs)
    return synth.as_recording()


# What c3dsim-2 stored (schema 1) for these two rowers with these options, kept as it was.
LEGACY: Final = Path(__file__).parent / "data" / "c3dsim-2-rower-cycles.json.gz"
LEGACY_OPTIONS: Final = {"cycles": {"mode": "auto", "points": 21}}


def test_a_result_c3dsim_2_stored_reads_as_the_numbers_computed_now() -> None:
    stored = json.loads(gzip.decompress(LEGACY.read_bytes()))
    assert stored["schema_version"] == 1 and stored["algorithm_version"] == "c3dsim-2"
    old = read_result(stored)
    analysed = analyse_with_curves(
        _rower(1), _rower(2, variability=0.03), parse_options(LEGACY_OPTIONS)
    )
    now = analysed.result
    assert old.algorithm_version == "c3dsim-2" and now.algorithm_version != old.algorithm_version

    def close(a: object, b: object, path: str = "") -> None:
        """Equal structure; numbers to 11 digits (the old sums: 17 digits, another order)."""
        if isinstance(b, dict):
            assert isinstance(a, dict) and set(a) == set(b), path
            for key in b:
                close(a[key], b[key], f"{path}.{key}")
        elif isinstance(b, list):
            assert isinstance(a, list) and len(a) == len(b), path
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                close(x, y, f"{path}[{i}]")
        elif isinstance(b, float):
            assert a == pytest.approx(b, rel=1e-11, abs=1e-12), path
        else:
            assert a == b, path

    # Schema 1 had no count of undefined CMC channels: the rest of the pooled level.
    pooled = {"cmc_undefined_channels"}
    close(old.indicators.model_dump(exclude=pooled), now.indicators.model_dump(exclude=pooled))
    for name in ("x", "y", "z"):
        close(old.per_axis.axis(name).model_dump(), now.per_axis.axis(name).model_dump())
    assert len(old.per_marker) == len(now.per_marker) == 14
    for was, is_ in zip(old.per_marker, now.per_marker, strict=True):
        assert (was.label, was.frames) == (is_.label, is_.frames)
        close(
            was.model_dump(exclude={"label", "undefined"}),
            is_.model_dump(exclude={"label", "undefined"}),
        )
        assert was.undefined == is_.undefined  # the prose read back as the codes
    assert old.cycles is not None and now.cycles is not None
    assert [c.index for c in old.cycles.per_cycle] == [c.index for c in now.cycles.per_cycle]
    for was_c, is_c in zip(old.cycles.per_cycle, now.cycles.per_cycle, strict=True):
        close(was_c.model_dump(), is_c.model_dump())
    assert old.set_aside == now.set_aside and old.options == now.options
    # Its mean cycles, kept inside it to 0.01 mm, are the curves stored now.
    curves = legacy_curves(stored)
    assert curves is not None and analysed.curves is not None
    assert curves.labels == analysed.curves.labels
    for role in ("reference", "candidate"):
        for label in curves.labels:
            was_curve, now_curve = (
                curves.mean_cycle(role, label),
                analysed.curves.mean_cycle(role, label),
            )
            assert was_curve is not None and now_curve is not None
            assert np.allclose(was_curve, now_curve, atol=0.0051, equal_nan=True)


def test_the_stored_c3dsim_2_result_fits_the_schema_1_description() -> None:
    stored = json.loads(gzip.decompress(LEGACY.read_bytes()))
    described = ComparisonResultV1.model_validate(stored)
    assert described.model_dump() == stored  # nothing dropped: served as stored
    assert ComparisonResultV1.model_json_schema()["properties"]["schema_version"]["const"] == 1
