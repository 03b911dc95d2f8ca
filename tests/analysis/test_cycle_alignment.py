"""Must-show 3 of issue 5: the paper's failure on cyclic movements, fixed by cycle alignment.

The paper's Table 1 scored two sets of ten strokes of one rower r = -0.83: frame
i of one set met frame i of the other, whatever phase each was in. Here two
parts of one in-place cyclic recording stand for the two sets; where the
recording is split sets the phase each part starts at, so several splits are
tried. Then whole trials: repetitions of one movement must rank above two
different movements under the same aligned comparison.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from typing import Any

import pytest

from services.analysis.pipeline import analyse
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.options import parse_options
from tests.conftest import CORPUS

TREADMILL = "gaitalytics/tests/treadmill_events.c3d"
CYCLING = "c3dr/inst/extdata/example.c3d"
WHEELCHAIR = "kineticstoolkit/data/kinematics_racing_propulsion.c3d"
SPLITS = (1 / 2, 1 / 3, 3 / 5)  # the middle frame, and two other phases
ALIGNED: dict[str, Any] = {"cycles": {"mode": "auto"}, "space": {"mode": "rigid"}}


def _part(recording: Recording, start: int, stop: int) -> Recording:
    return dataclasses.replace(
        recording,
        positions_mm=recording.positions_mm[start:stop].copy(),
        first_frame=recording.first_frame + start,
        events=tuple(dataclasses.replace(e, frame=e.frame - start) for e in recording.events),
    )


def _halves(path: str, split: float) -> tuple[Recording, Recording]:
    recording = load_recording(CORPUS / path)
    middle = round(recording.frames * split)
    return _part(recording, 0, middle), _part(recording, middle, recording.frames)


@pytest.mark.parametrize("split", SPLITS, ids=lambda s: f"split{s:.2f}")
@pytest.mark.parametrize(
    ("path", "source", "floor"),
    [(TREADMILL, "events", 0.9), (CYCLING, "marker", 0.9), (WHEELCHAIR, "marker", None)],
    ids=["treadmill", "cycling", "wheelchair"],
)
def test_two_parts_of_one_cyclic_recording_agree_once_cycles_are_aligned(
    path: str, source: str, floor: float | None, split: float, report: Callable[[str], None]
) -> None:
    first, second = _halves(path, split)

    default = analyse(first, second, parse_options({}))
    cycles = analyse(first, second, parse_options({"cycles": {"mode": "auto"}})).cycles
    assert cycles is not None

    assert cycles.reference.source == cycles.candidate.source == source
    per_cycle = [c.pearson for c in cycles.per_cycle if c.pearson is not None]
    assert len(per_cycle) == cycles.candidate.count >= 2
    mean_r = sum(per_cycle) / len(per_cycle)
    assert cycles.summary.pearson.mean == pytest.approx(mean_r, rel=1e-12)
    r_default = default.indicators.pearson
    assert r_default is not None
    # Frame by frame the two parts are out of phase: far below, often near 0 or negative.
    assert r_default < mean_r - 0.5
    if floor is not None:
        assert mean_r > floor
    report(
        f"cycles, {path.rsplit('/', 1)[1]} split at {split:.2f}: r frame by frame "
        f"{r_default:+.3f}; {cycles.reference.count} and {cycles.candidate.count} "
        f"cycles ({source}), mean per-cycle r {mean_r:.4f}"
    )


WALKING = [f"c3dio/tests/c3d_org_samples/sample_26/Walking_Hybrid_1_{i}.c3d" for i in range(1, 6)]
S4_GAIT = [f"c3d-parser/tests/data/Sydney/dynamic/S4-AMGait0{i}.c3d" for i in range(3, 8)]
NEGATIVE = (
    "opensim/OpenSim/Tests/shared/doubleLegLanding.c3d",
    "opensim/OpenSim/Tests/shared/sideCutting.c3d",
)


def _aligned_r(reference: str, candidate: str) -> float:
    result = analyse(
        load_recording(CORPUS / reference),
        load_recording(CORPUS / candidate),
        parse_options(ALIGNED),
    )
    assert result.cycles is not None and result.cycles.summary.pearson.mean is not None
    return result.cycles.summary.pearson.mean


def test_repetitions_of_one_movement_rank_above_two_different_movements(
    report: Callable[[str], None],
) -> None:
    repetitions = {
        f"{group} {a.rsplit('/', 1)[1]} vs {b.rsplit('/', 1)[1]}": _aligned_r(a, b)
        for group, files in (("Qualisys walking", WALKING), ("S4-AM gait", S4_GAIT))
        for a, b in itertools.combinations(files, 2)
    }
    control = _aligned_r(*NEGATIVE)

    assert len(repetitions) == 20
    worst = min(repetitions, key=repetitions.__getitem__)
    assert repetitions[worst] > control, (worst, repetitions[worst], control)
    report(
        f"ranking under cycles + rigid: 20 repetition pairs, mean per-cycle r "
        f"{min(repetitions.values()):.4f}..{max(repetitions.values()):.4f} (lowest: {worst}); "
        f"landing vs cutting {control:.4f}"
    )


def test_walking_both_ways_needs_the_spatial_alignment() -> None:
    # S4-AMGait03 and 04 walk in opposite directions: frame by frame r is about
    # -1; cycles alone fix the phase, the rigid fit the direction.
    a, b = (load_recording(CORPUS / path) for path in S4_GAIT[:2])
    default = analyse(a, b, parse_options({})).to_dict()["indicators"]["pearson"]
    cycles_only = analyse(a, b, parse_options({"cycles": {"mode": "auto"}})).to_dict()
    rigid = analyse(a, b, parse_options(ALIGNED)).to_dict()
    assert default < -0.9
    assert cycles_only["cycles"]["summary"]["pearson"]["mean"] < 0.0
    assert rigid["cycles"]["summary"]["pearson"]["mean"] > 0.99
    (transform,) = rigid["alignment"]["space"]["per_cycle"]
    assert transform["rotation_deg"] == pytest.approx(180.0, abs=15.0)
