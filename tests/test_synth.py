"""The synthetic rower rows plausibly, deterministically, and perturbs as documented."""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import ezc3d
import numpy as np
import pytest

from services.synth import (
    SEGMENTS,
    Delay,
    InvalidPerturbation,
    InvalidSynthOptions,
    LateArms,
    Shift,
    Spikes,
    SynthRecording,
    parse_perturbation,
    synth_rowing,
    write_synth,
)


def _marker(synth: SynthRecording, label: str) -> np.ndarray:
    return synth.positions_mm[:, synth.labels.index(label)]


def _catch_frames(synth: SynthRecording) -> list[int]:
    return [e.frame for e in synth.events]


def test_same_seed_same_recording_other_seed_another() -> None:
    options = {"noise_mm": 1.0, "gap_fraction": 0.05, "variability": 0.05}
    first = synth_rowing(seed=4, **options)
    again = synth_rowing(seed=4, **options)
    other = synth_rowing(seed=5, **options)
    np.testing.assert_array_equal(first.positions_mm, again.positions_mm)
    assert first.events == again.events
    assert not np.array_equal(first.positions_mm, other.positions_mm, equal_nan=True)


@pytest.mark.parametrize("variability", [0.0, 0.1])
def test_segment_lengths_stay_constant(variability: float) -> None:
    synth = synth_rowing(variability=variability, perturbations=[LateArms(-0.4)], seed=2)
    for proximal, distal in SEGMENTS:
        length = np.linalg.norm(_marker(synth, proximal) - _marker(synth, distal), axis=1)
        assert np.ptp(length) < 1e-6, (proximal, distal)


def test_handle_travels_about_one_and_a_half_metres_at_about_one_metre_height() -> None:
    handle = _marker(synth_rowing(), "HANDLE")
    assert 1400.0 <= np.ptp(handle[:, 0]) <= 1550.0
    assert (np.abs(handle[:, 2] - 1000.0) <= 25.0).all()
    # The oval: higher on the way to the finish than on the way back.
    assert np.ptp(handle[:, 2]) >= 30.0


def test_seat_slides_about_half_a_metre_and_ankles_stay_on_the_stretcher() -> None:
    synth = synth_rowing()
    assert 500.0 <= np.ptp(_marker(synth, "SEAT")[:, 0]) <= 600.0
    for ankle in ("LANK", "RANK"):
        assert np.ptp(_marker(synth, ankle), axis=0).max() == 0.0


def test_knees_rise_at_the_catch() -> None:
    synth = synth_rowing()
    knee_z = _marker(synth, "LKNE")[:, 2]
    catches = _catch_frames(synth)
    assert knee_z[catches].min() > knee_z.min() + 250.0


def test_catches_are_where_the_handle_is_furthest_forward() -> None:
    synth = synth_rowing(strokes=6)
    handle_x = _marker(synth, "HANDLE")[:, 0]
    assert len(synth.events) == 6
    assert {(e.label, e.context) for e in synth.events} == {("Catch", "General")}
    for frame in _catch_frames(synth):
        window = handle_x[max(frame - 20, 0) : frame + 20]
        assert handle_x[frame] == pytest.approx(window.max(), abs=0.5)


def test_drive_takes_about_half_as_long_as_recovery() -> None:
    synth = synth_rowing(strokes=4)
    handle_x = _marker(synth, "HANDLE")[:, 0]
    catches = _catch_frames(synth)
    for start, end in itertools.pairwise(catches):
        finish = start + int(np.argmin(handle_x[start:end]))
        ratio = (finish - start) / (end - finish)
        assert 0.4 <= ratio <= 0.6


def test_drive_sequence_is_legs_then_trunk_then_arms() -> None:
    synth = synth_rowing(strokes=1, rate_hz=500.0)
    drive = slice(0, int(np.argmin(_marker(synth, "HANDLE")[:, 0])))
    hip = _marker(synth, "LHIP")[drive]
    shoulder = _marker(synth, "LSHO")[drive]
    wrist = _marker(synth, "LWRI")[drive]
    trunk_deg = np.degrees(np.arctan2(shoulder[:, 0] - hip[:, 0], shoulder[:, 2] - hip[:, 2]))
    arm_mm = np.linalg.norm(wrist - shoulder, axis=1)

    def halfway(values: np.ndarray) -> int:
        change = np.abs(values - values[0])
        return int(np.argmax(change >= change.max() / 2))

    assert halfway(hip[:, 0]) < halfway(trunk_deg) < halfway(arm_mm)


@pytest.mark.parametrize("strokes", [1, 7, 12])
def test_one_catch_event_per_stroke(strokes: int) -> None:
    assert len(synth_rowing(strokes=strokes).events) == strokes


@pytest.mark.parametrize("fraction", [0.02, 0.1, 0.3])
def test_gaps_are_the_asked_fraction_in_contiguous_runs(fraction: float) -> None:
    synth = synth_rowing(gap_fraction=fraction, seed=9)
    missing = np.isnan(synth.positions_mm)
    # A sample is missing on all three axes or on none.
    assert (missing.all(axis=2) == missing.any(axis=2)).all()
    missing_samples = missing.all(axis=2)
    assert missing_samples.mean() == pytest.approx(fraction, abs=0.002)
    run_starts = (np.diff(missing_samples.astype(np.int8), axis=0) == 1).sum()
    assert missing_samples.sum() / max(run_starts, 1) > 5.0  # runs, not scattered samples


def test_noise_has_the_asked_spread() -> None:
    clean = synth_rowing(seed=1)
    noisy = synth_rowing(noise_mm=2.0, seed=1)
    assert np.std(noisy.positions_mm - clean.positions_mm) == pytest.approx(2.0, rel=0.02)


def test_a_shift_moves_one_marker_and_nothing_else() -> None:
    base = synth_rowing(noise_mm=1.0, gap_fraction=0.05, seed=3)
    shifted = synth_rowing(
        noise_mm=1.0, gap_fraction=0.05, seed=3, perturbations=[Shift("HANDLE", (10.0, -5.0, 2.0))]
    )
    difference = shifted.positions_mm - base.positions_mm
    handle = base.labels.index("HANDLE")
    np.testing.assert_allclose(
        np.nanmax(np.abs(difference[:, handle] - [10.0, -5.0, 2.0])), 0.0, atol=1e-9
    )
    others = np.delete(difference, handle, axis=1)
    assert np.nanmax(np.abs(others)) == 0.0


def test_a_delay_starts_the_same_rowing_later() -> None:
    base = synth_rowing()
    delayed = synth_rowing(perturbations=[Delay(0.5)])
    np.testing.assert_allclose(delayed.positions_mm[50:], base.positions_mm[:-50], atol=1e-6)
    assert delayed.frames == base.frames
    assert _catch_frames(delayed) == [f + 50 for f in _catch_frames(base) if f + 50 < base.frames]


def test_late_arms_change_the_arms_not_the_legs() -> None:
    base = synth_rowing()
    late = synth_rowing(perturbations=[LateArms(0.3)])
    np.testing.assert_array_equal(_marker(late, "LKNE"), _marker(base, "LKNE"))
    assert np.abs(_marker(late, "HANDLE") - _marker(base, "HANDLE")).max() > 50.0


@pytest.mark.parametrize(("count", "amount"), [(4, 5.0), (20, -100.0)])
def test_spikes_give_the_papers_mse(count: int, amount: float) -> None:
    # k frames with every coordinate moved by d: MSE = k * d^2 / frames.
    base = synth_rowing()
    spiked = synth_rowing(perturbations=[Spikes(count, amount, alternate=True)])
    mse = np.mean((spiked.positions_mm - base.positions_mm) ** 2)
    assert mse == pytest.approx(count * amount**2 / base.frames, rel=1e-12)


def test_perturbations_parse_from_text() -> None:
    assert parse_perturbation("shift:LWRI:1,-2.5,3") == Shift("LWRI", (1.0, -2.5, 3.0))
    assert parse_perturbation("delay:-0.25") == Delay(-0.25)
    assert parse_perturbation("late-arms:0.2") == LateArms(0.2)
    assert parse_perturbation("spikes:4:100:alternate") == Spikes(4, 100.0, alternate=True)


@pytest.mark.parametrize(
    "text",
    ["wobble:1", "shift:LWRI:1,2", "delay:soon", "late-arms:0.9", "spikes:0:5", "spikes:4:5:x"],
)
def test_malformed_perturbations_are_refused(text: str) -> None:
    with pytest.raises(InvalidPerturbation):
        parse_perturbation(text)


def test_shifting_an_unknown_marker_is_refused() -> None:
    with pytest.raises(InvalidPerturbation, match="NOSE"):
        synth_rowing(perturbations=[Shift("NOSE", (1.0, 0.0, 0.0))])


@pytest.mark.parametrize(
    "options",
    [{"strokes": 0}, {"rate_hz": 0.0}, {"noise_mm": -1.0}, {"gap_fraction": 1.0}],
)
def test_impossible_options_are_refused(options: dict[str, Any]) -> None:
    with pytest.raises(InvalidSynthOptions):
        synth_rowing(**options)


def test_written_file_reads_back_through_ezc3d(tmp_path: Path) -> None:
    synth = synth_rowing(gap_fraction=0.05, noise_mm=0.5, seed=8)
    path = tmp_path / "rowing.c3d"
    write_synth(path, synth)

    c = ezc3d.c3d(str(path))
    points = np.transpose(c["data"]["points"][:3], (2, 1, 0))
    expected = synth.positions_mm.astype(np.float32).astype(np.float64)
    np.testing.assert_array_equal(points, expected)
    params = c["parameters"]
    assert tuple(params["POINT"]["LABELS"]["value"]) == synth.labels
    assert params["POINT"]["RATE"]["value"][0] == synth.rate_hz
    assert params["EVENT"]["LABELS"]["value"] == ["Catch"] * 10
    seconds = params["EVENT"]["TIMES"]["value"][1]
    np.testing.assert_allclose(seconds, [e.time_s for e in synth.events], rtol=1e-6)
