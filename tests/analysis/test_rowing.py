"""Rowing strokes read from the synthetic rower, checked against the rower's own model.

The synthesiser's definitions (``services.synth.stroke``) give the expected
values: the stroke period is 60 / rate, the drive is ``drive_fraction`` of it,
and the late-arms fault moves the start of the arm pull's window. Where the
geometry makes a value non-trivial (when the arm speed peaks), the test
evaluates the synthesiser's kinematic model itself at 10 kHz, with the lab's
-x as the drive axis known from ``services.synth.body``, without any of the
detection, smoothing or axis finding under test.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cli import main
from services.analysis.rowing import (
    RowingMetrics,
    RowingNotApplicable,
    rowing_difference,
    rowing_from_recording,
    stroke_cycles,
    stroke_metrics,
)
from services.c3d.load import load_recording
from services.synth import LateArms, Rower, SynthRecording, synth_rowing
from services.synth.kinematics import pose
from services.synth.stroke import DRIVE_FRACTION, phases_at, plan_strokes


def _metrics(synth: SynthRecording, handle: str | None = None) -> RowingMetrics:
    return stroke_metrics(synth.positions_mm, synth.labels, synth.rate_hz, handle)


@pytest.mark.parametrize("rate_spm", [20.0, 26.0, 34.0])
def test_the_stroke_rate_is_the_synthesised_one(rate_spm: float) -> None:
    synth = synth_rowing(strokes=10, stroke_rate_spm=rate_spm)
    metrics = _metrics(synth)
    assert abs(metrics.stroke_rate_spm.mean - rate_spm) < 0.3
    # Ten strokes rowed between two held catches: the catches at the very
    # start and end are not minima inside the signal, so 8 whole strokes.
    assert metrics.strokes == 8
    # Each stroke runs from one synthesised Catch event to the next (+-2 frames).
    events = [e.frame for e in synth.events]
    for stroke in metrics.per_stroke:
        assert min(abs(stroke.catch_frame - f) for f in events) <= 2


@pytest.mark.parametrize("fraction", [0.33, 0.45])
def test_the_drive_recovery_ratio_follows_the_drive_fraction(fraction: float) -> None:
    metrics = _metrics(synth_rowing(stroke_rate_spm=26.0, drive_fraction=fraction))
    expected = fraction / (1.0 - fraction)
    assert abs(metrics.drive_recovery_ratio.mean - expected) < 0.03
    period_s = 60.0 / 26.0
    assert abs(metrics.drive_s.mean - fraction * period_s) < 0.03
    assert abs(metrics.recovery_s.mean - (1.0 - fraction) * period_s) < 0.03


def _model_peaks_pct(late_arms: float) -> tuple[float, float, float]:
    """Legs, trunk, arms speed peaks in % of the drive, from the model's own equations.

    One stroke of the noise-free model at 10 kHz; the drive runs from the catch
    to ``DRIVE_FRACTION`` of the period (the synthesiser's definition), speeds
    along the lab's -x (the rower faces +x, so the drive pulls towards -x).
    """
    rower = Rower()
    plan = plan_strokes(
        rower=rower, strokes=3, stroke_rate_spm=28.0, variability=0.0, rng=np.random.default_rng(0)
    )
    rate_hz = 10_000.0
    start, period = float(plan.starts_s[1]), float(plan.periods_s[1])
    t_s = start + np.arange(round(DRIVE_FRACTION * period * rate_hz) + 1) / rate_hz
    positions, labels = pose(phases_at(t_s, plan=plan, rower=rower, arms_delay=late_arms), rower)

    def back(label: str) -> np.ndarray:
        along: np.ndarray = -positions[:, labels.index(label), 0]
        return along

    def peak(path: np.ndarray) -> float:
        return 100.0 * int(np.argmax(np.gradient(path))) / float(path.shape[0] - 1)

    return (
        peak(back("SEAT")),
        peak(back("LSHO") - back("LHIP")),
        peak(back("HANDLE") - back("LSHO")),
    )


def test_late_arms_moves_the_arm_peak_by_what_the_model_says_and_nothing_else() -> None:
    reference = _metrics(synth_rowing(stroke_rate_spm=28.0))
    late = _metrics(synth_rowing(stroke_rate_spm=28.0, perturbations=[LateArms(0.3)]))
    model_reference, model_late = _model_peaks_pct(0.0), _model_peaks_pct(0.3)
    expected_shift = model_late[2] - model_reference[2]
    # The window moves from (0.45, 1.0) to (0.75, 1.0) of the drive: its middle
    # by 15 %; the arm geometry (a shortening arm under a falling shoulder)
    # makes the speed peak move a little less, which the model gives.
    assert 10.0 < expected_shift < 15.0
    ref_seq, late_seq = reference.sequence, late.sequence
    assert ref_seq.arms_pct is not None and late_seq.arms_pct is not None
    assert ref_seq.legs_pct is not None and late_seq.legs_pct is not None
    assert ref_seq.trunk_pct is not None and late_seq.trunk_pct is not None
    # Stated tolerances: 1.5 % of the drive for the arm shift, 1 % for legs and
    # trunk staying where they were (a frame is 1.4 % of this 0.71 s drive;
    # the peaks are timed to a fraction of a frame).
    assert abs((late_seq.arms_pct - ref_seq.arms_pct) - expected_shift) < 1.5
    assert abs(late_seq.legs_pct - ref_seq.legs_pct) < 1.0
    assert abs(late_seq.trunk_pct - ref_seq.trunk_pct) < 1.0
    # And the order a coach expects, close to the model's instants (2 %: the
    # detected catch and finish are the handle's extremes, not the phase edges).
    assert ref_seq.legs_pct < ref_seq.trunk_pct < ref_seq.arms_pct
    for measured, model in zip(
        (ref_seq.legs_pct, ref_seq.trunk_pct, ref_seq.arms_pct), model_reference, strict=True
    ):
        assert abs(measured - model) < 2.0
    difference = rowing_difference(reference, late)
    assert difference["sequence"]["arms_pct"] == pytest.approx(late_seq.arms_pct - ref_seq.arms_pct)


@pytest.mark.parametrize("rate_spm", [20.0, 26.0, 34.0])
def test_noise_and_gaps_change_the_stroke_rate_by_less_than_a_fifth_of_a_stroke(
    rate_spm: float,
) -> None:
    clean = _metrics(synth_rowing(stroke_rate_spm=rate_spm, seed=7))
    dirty_synth = synth_rowing(stroke_rate_spm=rate_spm, noise_mm=2.0, gap_fraction=0.02, seed=7)
    assert np.isnan(dirty_synth.positions_mm).any()
    dirty = _metrics(dirty_synth)
    assert abs(dirty.stroke_rate_spm.mean - clean.stroke_rate_spm.mean) < 0.2
    assert dirty.strokes >= clean.strokes - 2
    # And the rest of what a coach reads stays put (stated tolerances: 3 % of the
    # drive for the sequence, 0.02 for the ratio, 2 mm of stroke, 2 % of speed).
    assert abs(dirty.drive_recovery_ratio.mean - clean.drive_recovery_ratio.mean) < 0.02
    assert abs(dirty.stroke_length_mm.mean - clean.stroke_length_mm.mean) < 2.0
    assert dirty.handle_peak_speed_m_s.mean == pytest.approx(
        clean.handle_peak_speed_m_s.mean, rel=0.02
    )
    for part in ("legs_pct", "trunk_pct", "arms_pct"):
        noisy, exact = getattr(dirty.sequence, part), getattr(clean.sequence, part)
        assert noisy is not None and exact is not None
        assert abs(noisy - exact) < 3.0, part


def test_stroke_length_and_peak_speed_match_the_handle_path() -> None:
    synth = synth_rowing(stroke_rate_spm=28.0)
    metrics = _metrics(synth)
    handle = synth.positions_mm[:, synth.labels.index("HANDLE")]
    speed_m_s = np.linalg.norm(np.diff(handle, axis=0), axis=1) * synth.rate_hz / 1000.0
    for stroke in metrics.per_stroke:
        x = handle[stroke.catch_frame : stroke.next_catch_frame + 1, 0]
        # The handle travels from its foremost x (catch) to its hindmost (finish).
        assert stroke.length_mm == pytest.approx(float(x.max() - x.min()), abs=2.0)
        drive = speed_m_s[stroke.catch_frame : stroke.finish_frame]
        assert stroke.handle_peak_speed_m_s == pytest.approx(float(drive.max()), rel=0.02)
    # The drive axis is the rail, pointing from the flywheel (+x) to the rower.
    assert metrics.drive_axis[0] == pytest.approx(-1.0, abs=1e-3)
    assert metrics.catch_side == "feet"


def test_consistency_is_the_spread_of_the_synthesised_strokes() -> None:
    synth = synth_rowing(strokes=14, stroke_rate_spm=26.0, variability=0.05, seed=11)
    metrics = _metrics(synth)
    plan = plan_strokes(
        rower=Rower(),
        strokes=14,
        stroke_rate_spm=26.0,
        variability=0.05,
        rng=np.random.default_rng(np.random.SeedSequence(11).spawn(3)[0]),
    )
    # Stroke k of the plan starts at starts_s[k]; match each detected stroke to it.
    starts = plan.starts_s * synth.rate_hz
    drives = []
    for stroke in metrics.per_stroke:
        k = int(np.argmin(np.abs(starts - stroke.catch_frame)))
        drives.append(DRIVE_FRACTION * plan.periods_s[k])
    expected_cv = float(np.std(drives, ddof=1) / np.mean(drives))
    assert expected_cv > 0.02
    assert metrics.consistency.drive_s_cv == pytest.approx(expected_cv, rel=0.25)
    lengths = [s.length_mm for s in metrics.per_stroke]
    assert metrics.consistency.stroke_length_cv == pytest.approx(
        float(np.std(lengths, ddof=1) / np.mean(lengths))
    )
    assert metrics.consistency.stroke_length_cv > 0.0


def _rotation_z(degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def test_strokes_do_not_depend_on_the_lab_axes() -> None:
    synth = synth_rowing(stroke_rate_spm=30.0, variability=0.03, seed=2)
    upright = _metrics(synth)
    # The ergometer turned 130 degrees in the lab and moved: the catch must still
    # be found at the flywheel end (``cycles`` with a fixed axis would cut at finishes).
    turned = synth.positions_mm @ _rotation_z(130.0).T + np.array([500.0, -2000.0, 10.0])
    rotated = stroke_metrics(turned, synth.labels, synth.rate_hz)
    assert rotated.strokes == upright.strokes
    assert [s.catch_frame for s in rotated.per_stroke] == [
        s.catch_frame for s in upright.per_stroke
    ]
    assert rotated.drive_recovery_ratio.mean == pytest.approx(upright.drive_recovery_ratio.mean)
    assert rotated.sequence.arms_pct == pytest.approx(upright.sequence.arms_pct, abs=1e-6)


def test_without_foot_markers_the_seat_tells_the_catch() -> None:
    synth = synth_rowing(stroke_rate_spm=24.0)
    keep = [i for i, label in enumerate(synth.labels) if not label.endswith("ANK")]
    with_feet = _metrics(synth)
    without = stroke_metrics(
        synth.positions_mm[:, keep], [synth.labels[i] for i in keep], synth.rate_hz
    )
    assert without.catch_side == "seat"
    assert without.body.feet == ()
    assert [s.catch_frame for s in without.per_stroke] == [
        s.catch_frame for s in with_feet.per_stroke
    ]


def test_with_neither_feet_nor_seat_nor_hips_the_catch_cannot_be_told() -> None:
    synth = synth_rowing()
    keep = [i for i, label in enumerate(synth.labels) if label in ("HANDLE", "LWRI", "RELB")]
    with pytest.raises(RowingNotApplicable, match="cannot tell the catch from the finish"):
        stroke_metrics(synth.positions_mm[:, keep], [synth.labels[i] for i in keep], 100.0)


def test_the_handle_is_found_by_label_or_named() -> None:
    synth = synth_rowing(strokes=5)
    labels = ["Rower:Erg_Handle" if label == "HANDLE" else label for label in synth.labels]
    found = stroke_metrics(synth.positions_mm, labels, synth.rate_hz)
    assert found.handle == "Rower:Erg_Handle"
    named = stroke_metrics(synth.positions_mm, labels, synth.rate_hz, handle="erg_handle")
    assert named.per_stroke == found.per_stroke
    with pytest.raises(RowingNotApplicable, match="does not have"):
        stroke_metrics(synth.positions_mm, labels, synth.rate_hz, handle="BAR")
    plain = ["BAR" if label == "HANDLE" else label for label in synth.labels]
    with pytest.raises(RowingNotApplicable, match="no marker label says 'handle'") as error:
        stroke_metrics(synth.positions_mm, plain, synth.rate_hz)
    assert error.value.code == "rowing_not_applicable"
    two = ["HANDLE" if label == "SEAT" else label for label in plain]
    two[plain.index("BAR")] = "handle_L"
    two[plain.index("SEAT")] = "handle_R"
    with pytest.raises(RowingNotApplicable, match="2 marker labels say 'handle'"):
        stroke_metrics(synth.positions_mm, two, synth.rate_hz)


def test_a_still_handle_has_no_strokes() -> None:
    synth = synth_rowing(strokes=3)
    still = synth.positions_mm.copy()
    still[:, synth.labels.index("HANDLE")] = [1500.0, 0.0, 1000.0]
    with pytest.raises(RowingNotApplicable, match="no strokes on the handle"):
        stroke_metrics(still, synth.labels, synth.rate_hz)


def test_the_cli_writes_a_rower_with_the_drive_fraction_asked(tmp_path: Path) -> None:
    path = tmp_path / "rower.c3d"
    assert main(["synth", str(path), "--stroke-rate", "32", "--drive-fraction", "0.4"]) == 0
    metrics = rowing_from_recording(load_recording(path))
    assert abs(metrics.drive_recovery_ratio.mean - 0.4 / 0.6) < 0.03
    assert abs(metrics.stroke_rate_spm.mean - 32.0) < 0.3
    assert main(["synth", str(tmp_path / "bad.c3d"), "--drive-fraction", "0.9"]) == 2
    assert not (tmp_path / "bad.c3d").exists()


def test_the_result_form_is_json_ready() -> None:
    metrics = _metrics(synth_rowing(strokes=4))
    out = metrics.to_dict()
    assert out["strokes"] == len(out["per_stroke"]) == metrics.strokes
    assert out["stroke_rate_spm"]["mean"] == metrics.stroke_rate_spm.mean
    assert set(out["sequence"]) == {"legs_pct", "trunk_pct", "arms_pct"}
    assert out["per_stroke"][0]["finish_frame"] == metrics.per_stroke[0].finish_frame


def test_strokes_become_the_cycles_compared() -> None:
    synth = synth_rowing(strokes=6, stroke_rate_spm=24.0)
    metrics = _metrics(synth)
    detection = stroke_cycles(metrics)
    assert [(c.start, c.end) for c in detection.cycles] == [
        (s.catch_frame, s.next_catch_frame) for s in metrics.per_stroke
    ]
    # Consecutive strokes share their catch, as cycles share their boundary.
    for before, after in zip(detection.cycles, detection.cycles[1:], strict=False):
        assert before.end == after.start
    assert detection.detail["marker"] == "HANDLE"
    assert detection.to_dict(synth.rate_hz)["count"] == metrics.strokes
