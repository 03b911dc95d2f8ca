"""Recordings split into the cycles their events or their movement mark, checked another way."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
from collections.abc import Callable
from typing import Any

import ezc3d
import numpy as np
import pytest

from services.analysis.cycles import (
    Axis,
    Cycle,
    CycleDetection,
    NoCycles,
    cycles_from_events,
    cycles_from_marker,
    detect_cycles,
    normalise_cycles,
)
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.indicators.errors import NothingToCompare
from services.synth import synth_rowing
from tests.conftest import CORPUS

TREADMILL = CORPUS / "gaitalytics/tests/treadmill_events.c3d"
CYCLING = CORPUS / "c3dr/inst/extdata/example.c3d"
WHEELCHAIR = CORPUS / "kineticstoolkit/data/kinematics_racing_propulsion.c3d"
# A rat on a runway: one right foot strike, no repeated movement.
ONE_STRIKE = (
    CORPUS / "neurokin/tests/test_data/neural_correlates_test_data/230619/NWE00163/13/runway_13.c3d"
)


@pytest.fixture(scope="module")
def treadmill() -> Recording:
    return load_recording(TREADMILL)


@pytest.fixture(scope="module")
def cycling() -> Recording:
    return load_recording(CYCLING)


@pytest.fixture(scope="module")
def wheelchair() -> Recording:
    return load_recording(WHEELCHAIR)


def _boundaries(detection: CycleDetection) -> list[int]:
    return [c.start for c in detection.cycles] + [detection.cycles[-1].end]


def _strike_frames_from_file(context: str) -> list[int]:
    """Foot strike frames straight from EVENT:TIMES, through ezc3d, not our reader."""
    c3d = ezc3d.c3d(str(TREADMILL))
    event = c3d["parameters"]["EVENT"]
    times = np.asarray(event["TIMES"]["value"])  # (2, n): minutes, seconds
    rate = float(c3d["header"]["points"]["frame_rate"])
    first_frame = int(c3d["header"]["points"]["first_frame"]) + 1  # ezc3d counts from 0
    frames = int(c3d["header"]["points"]["last_frame"]) - first_frame + 2
    strikes = [
        round((60.0 * times[0, i] + times[1, i]) * rate) + 1 - first_frame
        for i, (label, ctx) in enumerate(
            zip(event["LABELS"]["value"], event["CONTEXTS"]["value"], strict=True)
        )
        if label.strip() == "Foot Strike" and ctx.strip() == context
    ]
    return sorted(f for f in strikes if 0 <= f < frames)


def _as_recording(synth_kwargs: dict[str, Any], strokes: int) -> tuple[Recording, list[int]]:
    synth = synth_rowing(strokes=strokes, **synth_kwargs)
    recording = synth.as_recording()
    return recording, [e.frame for e in synth.events]


def _slice(recording: Recording, start: int, stop: int) -> Recording:
    return dataclasses.replace(
        recording, positions_mm=recording.positions_mm[start:stop], events=()
    )


# --- events ----------------------------------------------------------------------------


def test_treadmill_splits_at_its_right_foot_strikes(treadmill: Recording) -> None:
    detection = cycles_from_events(treadmill)

    # The file has 11 right and 11 left foot strikes: the tie goes to Right.
    assert detection.source == "events"
    assert detection.detail["label"] == "Foot Strike"
    assert detection.detail["context"] == "Right"
    strikes = _strike_frames_from_file("Right")
    assert len(strikes) == 11
    assert len(detection.cycles) == len(strikes) - 1
    assert np.abs(np.subtract(_boundaries(detection), strikes)).max() <= 1
    # Consecutive cycles share their boundary frame.
    for before, after in zip(detection.cycles, detection.cycles[1:], strict=False):
        assert before.end == after.start


def test_treadmill_left_context_and_label_without_case(treadmill: Recording) -> None:
    detection = cycles_from_events(treadmill, "foot strike", "left")

    assert detection.detail["context"] == "Left"
    strikes = _strike_frames_from_file("Left")
    assert np.abs(np.subtract(_boundaries(detection), strikes)).max() <= 1


def test_heel_minima_fall_just_before_the_foot_strikes(
    treadmill: Recording, report: Callable[[str], None]
) -> None:
    # On this treadmill the subject walks towards -y (the ASIS markers are at
    # lower y than the PSIS ones), so the heel's minimum along +y is its most
    # forward point, reached at the end of swing just before initial contact.
    from_events = cycles_from_events(treadmill)
    detection = cycles_from_marker(treadmill, "RHEE", axis="y")

    strikes = np.array(_strike_frames_from_file("Right"))
    boundaries = np.array(_boundaries(detection))
    nearest = strikes[np.abs(boundaries[:, None] - strikes[None, :]).argmin(axis=1)]
    lead = boundaries - nearest
    report(
        f"cycles treadmill RHEE/y: {len(detection.cycles)} cycles "
        f"(events: {len(from_events.cycles)}), period {detection.detail['period_s']:.3f} s, "
        f"boundary - foot strike {lead.min()}..{lead.max()} frames"
    )
    # The first strike is 6 frames into the file, too close to the edge for its
    # minimum to be confirmed, so one cycle fewer than the events give.
    assert abs(len(detection.cycles) - len(from_events.cycles)) <= 1
    # Heel-position methods of gait-event detection (the heel's most anterior
    # point) precede contact by a few tens of ms; 60 ms = 6 frames at 100 Hz is
    # a twentieth of a stride. Each strike is matched at most once.
    assert np.all((lead >= -6) & (lead <= 1))
    assert len(set(nearest.tolist())) == len(nearest)
    # The period agrees with the events' stride time.
    stride_s = float(np.median(np.diff(strikes))) / treadmill.rate_hz
    assert detection.detail["period_s"] == pytest.approx(stride_s, rel=0.02)


def test_no_boundary_or_cycle_is_taken_across_a_long_gap(treadmill: Recording) -> None:
    whole = cycles_from_marker(treadmill, "RHEE", axis="y")
    gap = slice(500, 600)  # 1 s, longer than the 0.25 s bridged and trusted
    holed = treadmill.positions_mm.copy()
    holed[gap, treadmill.labels.index("RHEE")] = np.nan

    detection = cycles_from_marker(dataclasses.replace(treadmill, positions_mm=holed), "RHEE", "y")

    kept = [c for c in whole.cycles if c.end < gap.start or c.start >= gap.stop]
    assert detection.cycles == tuple(kept)
    assert len(kept) < len(whole.cycles)


def test_period_limits_are_checked(treadmill: Recording) -> None:
    with pytest.raises(ValueError, match="min_period_s"):
        cycles_from_marker(treadmill, "RHEE", min_period_s=2.0, max_period_s=1.0)
    with pytest.raises(ValueError, match="max_period_s"):
        cycles_from_marker(treadmill, "RHEE", max_period_s=-1.0)
    # Allowing only periods around the true stride finds the same cycles.
    allowed = cycles_from_marker(treadmill, "RHEE", "y", min_period_s=0.9, max_period_s=1.4)
    assert allowed.cycles == cycles_from_marker(treadmill, "RHEE", "y").cycles


def test_auto_mode_uses_events_when_there_are_enough(treadmill: Recording) -> None:
    assert detect_cycles(treadmill, "auto") == cycles_from_events(treadmill)


def test_the_main_axis_of_a_heel_is_the_walking_direction(treadmill: Recording) -> None:
    detection = cycles_from_marker(treadmill, "rhee")

    axis = np.array(detection.detail["axis"])
    assert np.linalg.norm(axis) == pytest.approx(1.0)
    # Principal direction of the heel path, less its straight-line drift (fitted
    # here with polyfit), computed here with an SVD.
    xyz = treadmill.positions_mm[:, treadmill.labels.index("RHEE")]
    t = np.flatnonzero(~np.isnan(xyz[:, 0]))
    xyz = xyz[t]
    xyz = xyz - np.stack([np.polyval(np.polyfit(t, xyz[:, k], 1), t) for k in range(3)], axis=1)
    direction = np.linalg.svd(xyz - xyz.mean(axis=0), full_matrices=False)[2][0]
    assert abs(float(direction @ axis)) == pytest.approx(1.0, abs=1e-9)
    # Oriented with its largest lab component (y, the belt) positive.
    assert int(np.argmax(np.abs(axis))) == 1 and axis[1] > 0


# --- cycling ---------------------------------------------------------------------------


def _revolutions(xz: np.ndarray, window: int) -> np.ndarray:
    """Unwrapped angle of a path around its centre, in turns, after a moving average."""
    kernel = np.ones(window) / window
    smooth = np.stack([np.convolve(xz[:, i], kernel, mode="valid") for i in (0, 1)], axis=1)
    centred = smooth - smooth.mean(axis=0)
    turns = np.unwrap(np.arctan2(centred[:, 1], centred[:, 0])) / (2.0 * np.pi)
    # Pad back to the input length so index i is frame i (the window is centred).
    half = (window - 1) // 2
    return np.concatenate((np.full(half, turns[0]), turns, np.full(window - 1 - half, turns[-1])))


def test_cycling_counts_one_cycle_per_crank_revolution(
    cycling: Recording, report: Callable[[str], None]
) -> None:
    detection = cycles_from_marker(cycling)

    label = detection.detail["marker"]
    column = cycling.labels.index(label)
    # A foot on a pedal circles the crank in the sagittal (x, z) plane: count
    # revolutions by its angle around the path's centre, a different method
    # from the detector's autocorrelation and minima.
    xz = cycling.positions_mm[:, column][:, [0, 2]]
    assert not np.isnan(xz).any()
    turns = _revolutions(xz, window=round(0.05 * cycling.rate_hz))
    total = abs(turns[-1] - turns[0])
    report(
        f"cycles cycling {CYCLING.name}: marker {label}, {len(detection.cycles)} cycles, "
        f"{total:.2f} crank revolutions, period {detection.detail['period_s']:.3f} s"
    )
    # A span of R revolutions holds floor(R) whole cycles between two minima of
    # one phase, or one fewer when the spare fraction falls at both ends.
    assert math.floor(total) - 1 <= len(detection.cycles) <= math.floor(total)
    # And every detected cycle is one turn of the crank.
    per_cycle = np.abs(np.diff(turns[_boundaries(detection)]))
    assert np.all(np.abs(per_cycle - 1.0) < 0.1)


def test_auto_mode_falls_back_to_the_marker_without_events(cycling: Recording) -> None:
    detection = detect_cycles(cycling, "auto")

    assert detection.source == "marker"
    assert detection.cycles == cycles_from_marker(cycling).cycles


# --- rowing ----------------------------------------------------------------------------


def test_synthetic_rowing_catches_are_the_handle_minima_towards_the_rower() -> None:
    strokes = 10
    recording, catches = _as_recording({}, strokes)

    # The synth's x points towards the flywheel, so -x points to the rower.
    detection = cycles_from_marker(recording, "HANDLE", axis="-x")

    # N strokes are bounded by N + 1 catches: the first is frame 0 and the last
    # falls just after the final frame, and neither is a minimum with a sample
    # on both sides. The N - 1 catches inside give N - 2 whole cycles.
    assert len(catches) == strokes and catches[0] == 0
    assert len(detection.cycles) == strokes - 2
    assert np.abs(np.subtract(_boundaries(detection), catches[1:])).max() <= 1
    assert detection.detail["period_s"] == pytest.approx(60.0 / 28.0, rel=0.005)


def test_synthetic_rowing_main_axis_splits_at_the_finishes() -> None:
    strokes = 10
    recording, catches = _as_recording({}, strokes)

    detection = cycles_from_marker(recording, "handle")

    # The main axis is +x (towards the flywheel), so the minima are the
    # finishes, a third of a stroke (the drive) after each catch: all N of them
    # are inside the recording, giving N - 1 cycles.
    # (The handle's 20 mm oval tilts the axis a little out of the rail's line.)
    np.testing.assert_allclose(detection.detail["axis"], [1.0, 0.0, 0.0], atol=0.01)
    period_frames = 60.0 / 28.0 * recording.rate_hz
    finishes = (np.arange(strokes) + 1.0 / 3.0) * period_frames
    assert len(catches) == strokes
    assert len(detection.cycles) == strokes - 1
    # Within 2 frames (1 % of a stroke): the tilt above and the sampling
    # (boundaries are whole frames) move the minimum by a fraction of a frame each.
    assert np.abs(np.subtract(_boundaries(detection), finishes)).max() <= 2.0


def test_noisy_gappy_varying_rowing_still_splits_near_the_catches() -> None:
    recording, catches = _as_recording(
        {"noise_mm": 2.0, "gap_fraction": 0.05, "variability": 0.05, "seed": 3}, 10
    )
    assert np.isnan(recording.positions_mm).any()

    detection = cycles_from_marker(recording, "HANDLE", axis="-x")

    boundaries = np.array(_boundaries(detection))
    inner = np.array(catches[1:])
    nearest = np.abs(boundaries[:, None] - inner[None, :]).min(axis=1)
    # The catch is where the smootherstep's velocity, acceleration and jerk all
    # vanish, so the minimum is flat over several frames and 2 mm noise moves
    # it: 5 frames (50 ms, 2 % of a stroke) is the tolerance.
    assert len(detection.cycles) >= 7
    assert nearest.max() <= 5


def test_rowing_events_give_one_cycle_fewer_than_catches() -> None:
    recording, catches = _as_recording({}, 6)

    assert detect_cycles(recording, "auto").source == "marker"  # no Foot Strike
    detection = detect_cycles(recording, "auto", event_label="Catch")
    assert detection.source == "events"
    assert _boundaries(detection) == catches


# --- halves ----------------------------------------------------------------------------


@pytest.mark.parametrize("fraction", [1 / 2, 1 / 3])
def test_treadmill_halves_find_the_same_period(treadmill: Recording, fraction: float) -> None:
    split = round(fraction * treadmill.frames)
    first = cycles_from_marker(_slice(treadmill, 0, split))
    second = cycles_from_marker(_slice(treadmill, split, treadmill.frames))

    assert first.detail["period_s"] == pytest.approx(second.detail["period_s"], rel=0.1)
    assert len(first.cycles) >= 2 and len(second.cycles) >= 2


@pytest.mark.parametrize(("name", "axis"), [("wheelchair", "y"), ("cycling", "z")])
@pytest.mark.parametrize("fraction", [1 / 2, 1 / 3])
def test_a_part_finds_the_cycles_of_the_whole_in_it(
    request: pytest.FixtureRequest,
    report: Callable[[str], None],
    name: str,
    axis: Axis,
    fraction: float,
) -> None:
    recording: Recording = request.getfixturevalue(name)
    whole = cycles_from_marker(recording)
    whole_on_axis = cycles_from_marker(recording, whole.detail["marker"], axis=axis)
    whole_boundaries = np.array(_boundaries(whole_on_axis))
    split = round(fraction * recording.frames)

    for start, stop in ((0, split), (split, recording.frames)):
        part = _slice(recording, start, stop)
        # Detected alone, marker and axis chosen automatically: the period is
        # the whole's cycle length in that stretch (the cadence drifts, by
        # about 15 % over the cycling recording, so compare like with like).
        alone = cycles_from_marker(part)
        inside = [c for c in whole.cycles if start <= c.start and c.end < stop]
        local_s = float(np.median([c.end - c.start for c in inside])) / recording.rate_hz
        assert alone.detail["period_s"] == pytest.approx(local_s, rel=0.1)
        # With the whole's marker and axis fixed, whatever phase the part
        # starts at, its boundaries are the whole's (none invented, at most
        # one lost at each end).
        fixed = cycles_from_marker(part, whole.detail["marker"], axis=axis)
        found = np.array(_boundaries(fixed)) + start
        assert np.abs(found[:, None] - whole_boundaries[None, :]).min(axis=1).max() <= 2
        expected = np.sum((whole_boundaries > start) & (whole_boundaries < stop - 1))
        assert expected - 2 <= len(found) <= expected
        report(
            f"cycles {name} frames {start}..{stop}: {len(alone.cycles)} cycles on "
            f"{alone.detail['marker']}, period {alone.detail['period_s']:.3f} s "
            f"(whole there: {local_s:.3f} s)"
        )


def test_wheelchair_pushes(wheelchair: Recording, report: Callable[[str], None]) -> None:
    detection = cycles_from_marker(wheelchair)

    durations = np.diff(_boundaries(detection)) / wheelchair.rate_hz
    report(
        f"cycles wheelchair {WHEELCHAIR.name}: marker {detection.detail['marker']}, "
        f"{len(detection.cycles)} cycles, period {detection.detail['period_s']:.3f} s, "
        f"durations {durations.min():.3f}..{durations.max():.3f} s"
    )
    # The period is the typical push: within the range of the pushes found.
    assert durations.min() <= detection.detail["period_s"] <= durations.max()
    # The recording is 10 s of pushes; all but the partial ones at the ends are kept.
    duration_s = wheelchair.frames / wheelchair.rate_hz
    assert len(detection.cycles) >= math.floor(duration_s / durations.max()) - 2


# --- normalisation ---------------------------------------------------------------------


def test_normalised_linear_and_sinusoidal_signals_match_the_analytic_values() -> None:
    frames = 400
    t = np.arange(frames, dtype=np.float64)
    omega = 2.0 * np.pi / 80.0
    positions = np.stack(
        [
            np.stack([3.0 * t - 7.0, np.sin(omega * t), np.full(frames, 5.0)], axis=1),
            np.stack([-t, 100.0 * np.cos(omega * t), t * 0.5], axis=1),
        ],
        axis=1,
    )
    cycles = [Cycle(10, 90), Cycle(90, 157), Cycle(157, 399)]

    out = normalise_cycles(positions, cycles)

    assert out.shape == (3, 101, 2, 3)
    for k, cycle in enumerate(cycles):
        at = cycle.start + np.arange(101) * (cycle.end - cycle.start) / 100.0
        # Linear signals are reproduced exactly by linear interpolation.
        np.testing.assert_allclose(out[k, :, 0, 0], 3.0 * at - 7.0, atol=1e-9)
        np.testing.assert_allclose(out[k, :, 1, 0], -at, atol=1e-9)
        np.testing.assert_allclose(out[k, :, 1, 2], 0.5 * at, atol=1e-12)
        np.testing.assert_allclose(out[k, :, 0, 2], 5.0)
        # A sinusoid to within linear interpolation's bound h^2/8 max|f''|, h = 1 frame.
        np.testing.assert_allclose(out[k, :, 0, 1], np.sin(omega * at), atol=omega**2 / 8)
        np.testing.assert_allclose(
            out[k, :, 1, 1], 100.0 * np.cos(omega * at), atol=100.0 * omega**2 / 8
        )
    # 0 % and 100 % are the boundary frames themselves.
    np.testing.assert_array_equal(out[:, 0], positions[[c.start for c in cycles]])
    np.testing.assert_array_equal(out[:, -1], positions[[c.end for c in cycles]])


def test_normalisation_is_nan_where_a_bracketing_sample_is_missing() -> None:
    positions = np.arange(60 * 2 * 3, dtype=np.float64).reshape(60, 2, 3)
    positions[20, 0] = np.nan  # marker 0 missing in frame 20
    positions[50, 1] = np.nan  # marker 1 missing at the end frame

    # 50 frames over 100 steps: the points fall on whole and half frames.
    out = normalise_cycles(positions, [Cycle(0, 50)])

    at = np.arange(101) * 0.5
    touching = (at > 19.0) & (at < 21.0)  # 19.5, 20, 20.5
    assert np.isnan(out[0, touching, 0]).all()
    assert np.isfinite(out[0, ~touching, 0]).all()
    # Marker 1 is missing only at 100 %; 99.5 % of the way (49.5) touches it too.
    assert np.isnan(out[0, -2:, 1]).all() and np.isfinite(out[0, :-2, 1]).all()
    # Exactly on frame 19 and 21, the missing neighbour does not leak in.
    np.testing.assert_array_equal(out[0, 38, 0], positions[19, 0])
    np.testing.assert_array_equal(out[0, 42, 0], positions[21, 0])


def test_normalisation_refuses_cycles_outside_the_frames() -> None:
    positions = np.zeros((10, 1, 3))
    with pytest.raises(ValueError):
        normalise_cycles(positions, [Cycle(5, 10)])
    with pytest.raises(ValueError):
        normalise_cycles(positions, [Cycle(5, 5)])


# --- errors ----------------------------------------------------------------------------


def test_one_foot_strike_is_not_a_cycle() -> None:
    recording = load_recording(ONE_STRIKE)

    with pytest.raises(NoCycles) as raised:
        cycles_from_events(recording)

    assert raised.value.code == "no_cycles"
    assert "found 1 'Foot Strike' event with context 'Right'" in raised.value.message
    assert "need at least 2" in raised.value.message


def test_missing_label_names_the_events_that_are_there(treadmill: Recording) -> None:
    with pytest.raises(NoCycles) as raised:
        cycles_from_events(treadmill, "Catch")
    assert "no 'Catch' event" in raised.value.message
    assert "'Foot Off' (Left) x11" in raised.value.message

    with pytest.raises(NoCycles) as raised:
        cycles_from_events(treadmill, "Foot Strike", "General")
    assert "contexts found: 'Right' x11, 'Left' x11" in raised.value.message


def test_a_still_marker_has_no_cycles(treadmill: Recording) -> None:
    flat = treadmill.positions_mm.copy()
    flat[:, 0] = [100.0, 200.0, 300.0]
    recording = dataclasses.replace(treadmill, positions_mm=flat)

    with pytest.raises(NoCycles) as raised:
        cycles_from_marker(recording, "LASIS")

    assert "marker 'LASIS' does not move periodically" in raised.value.message
    assert "range 0.0 mm" in raised.value.message


def test_auto_mode_says_what_both_methods_found() -> None:
    recording = load_recording(ONE_STRIKE)

    with pytest.raises(NoCycles) as raised:
        detect_cycles(recording, "auto")

    assert raised.value.message.startswith("events: found 1 'Foot Strike' event")
    assert "marker: " in raised.value.message


def test_unknown_marker_lists_the_labels(treadmill: Recording) -> None:
    with pytest.raises(NoCycles, match=r"no marker 'HANDLE'.*LASIS, RASIS"):
        cycles_from_marker(treadmill, "HANDLE")


def test_no_cycles_is_a_failed_comparison_that_survives_pickling() -> None:
    error = NoCycles("found 1 'Foot Strike' event with context 'Right'; need at least 2")

    again = pickle.loads(pickle.dumps(error))

    assert isinstance(again, NothingToCompare) and type(again) is NoCycles
    assert again.code == "no_cycles"
    assert again.message == error.message


def test_to_dict_reports_times_in_seconds(treadmill: Recording) -> None:
    detection = cycles_from_events(treadmill)

    data = detection.to_dict(treadmill.rate_hz)

    json.dumps(data)  # JSON-ready as is, and so is the marker method's
    json.dumps(cycles_from_marker(treadmill).to_dict(treadmill.rate_hz))
    assert data["count"] == len(detection.cycles) == len(data["cycles"])
    assert data["source"] == "events"
    first = data["cycles"][0]
    assert first["start_s"] == pytest.approx(first["start"] / 100.0)
    assert first["duration_s"] == pytest.approx((first["end"] - first["start"]) / 100.0)
