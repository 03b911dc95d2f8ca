"""``{"rowing": {}}`` in a comparison: the strokes are the cycles, each side's coach numbers.

Two synthetic rowers at known rates and drive fractions (``services.synth``);
the expected values come from the synthesiser's parameters and from the
stroke frames themselves, not from the rowing module.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import analyse_with_curves
from services.analysis.rowing import RowingNotApplicable
from services.analysis.selection import unknown_labels
from services.c3d.labels import match_keys
from services.c3d.recording import Recording
from services.options import parse_options
from services.results.curves import Curves
from services.synth.rowing import synth_rowing
from services.synth.stroke import DRIVE_FRACTION

RATE_HZ = 100.0


def _rower(spm: float, seed: int, **kwargs: Any) -> Recording:
    synth = synth_rowing(strokes=8, stroke_rate_spm=spm, rate_hz=RATE_HZ, seed=seed, **kwargs)
    return synth.as_recording()


def test_rowing_gives_each_sides_stroke_rate_and_ratio_and_their_difference() -> None:
    reference = _rower(22.0, seed=1)
    candidate = _rower(30.0, seed=2, drive_fraction=0.45)
    analysis = analyse_with_curves(reference, candidate, parse_options({"rowing": {}}))
    result, curves = analysis.result, analysis.curves
    assert result.rowing is not None and curves is not None
    ref, cand, diff = result.rowing.reference, result.rowing.candidate, result.rowing.difference

    assert ref.handle == cand.handle == "HANDLE"
    assert ref.stroke_rate_spm.mean == pytest.approx(22.0, abs=0.3)
    assert cand.stroke_rate_spm.mean == pytest.approx(30.0, abs=0.3)
    default = DRIVE_FRACTION / (1.0 - DRIVE_FRACTION)  # the synthesiser's own 1/3 of a stroke
    assert ref.drive_recovery_ratio.mean == pytest.approx(default, abs=0.03)
    assert cand.drive_recovery_ratio.mean == pytest.approx(0.45 / 0.55, abs=0.03)
    assert cand.stroke_rate_spm.mean is not None and ref.stroke_rate_spm.mean is not None
    assert diff.stroke_rate_spm == pytest.approx(
        cand.stroke_rate_spm.mean - ref.stroke_rate_spm.mean, rel=1e-9
    )
    assert diff.strokes == cand.strokes - ref.strokes

    # The strokes are the compared cycles, catch to catch.
    assert result.cycles is not None
    for side, strokes in (("reference", ref), ("candidate", cand)):
        detection = getattr(result.cycles, side)
        table = curves.strokes(side)
        assert table is not None
        assert detection.count == strokes.strokes == len(table["rate_spm"])
        assert [c.start for c in detection.cycles] == table["catch_frame"]
        assert [c.end for c in detection.cycles] == table["next_catch_frame"]
        # Each stroke's rate is 60 s over its own catch-to-catch time.
        starts = np.array(table["catch_frame"], dtype=float)
        frames = np.array(table["next_catch_frame"], dtype=float) - starts
        rates = np.array(table["rate_spm"], dtype=float)
        assert rates == pytest.approx(60.0 * RATE_HZ / frames, rel=1e-12)
        assert rates.mean() == pytest.approx(strokes.stroke_rate_spm.mean, rel=1e-9)
    assert result.curves is not None and result.curves.rowing_strokes
    # No frame-count warning: strokes, not frames, are compared.
    assert not any("frames of the" in w for w in result.warnings)


def test_the_stroke_values_survive_the_curves_blob() -> None:
    analysis = analyse_with_curves(_rower(26.0, 3), _rower(26.0, 4), parse_options({"rowing": {}}))
    assert analysis.curves is not None
    read = Curves.from_bytes(analysis.curves.to_bytes())
    assert read.strokes("candidate") == analysis.curves.strokes("candidate")
    assert read.to_json()["rowing_strokes"] == analysis.curves.to_json()["rowing_strokes"]


def test_the_result_carries_no_per_stroke_list() -> None:
    result = analyse_with_curves(_rower(26.0, 5), _rower(28.0, 6), parse_options({"rowing": {}}))
    as_json = result.result.to_dict()["rowing"]
    assert set(as_json) == {"reference", "candidate", "difference"}
    assert "per_stroke" not in as_json["reference"]


def test_a_turned_lab_leaves_the_strokes_where_they_were() -> None:
    """The drive axis is each recording's own: a lab turned 130 degrees changes nothing."""
    reference = _rower(28.0, seed=7)
    angle = np.radians(130.0)
    turn = np.array(
        [[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0, 0, 1.0]]
    )
    turned = Recording(
        positions_mm=reference.positions_mm @ turn.T + np.array([300.0, -900.0, 0.0]),
        labels=reference.labels,
        match_keys=reference.match_keys,
        rate_hz=reference.rate_hz,
        first_frame=1,
        units="mm",
    )
    result = analyse_with_curves(reference, turned, parse_options({"rowing": {}})).result
    assert result.rowing is not None
    assert result.rowing.difference.stroke_rate_spm == pytest.approx(0.0, abs=1e-9)
    assert result.rowing.difference.strokes == 0
    assert result.rowing.candidate.drive_axis == pytest.approx(
        list(turn @ np.array(result.rowing.reference.drive_axis)), abs=1e-6
    )


def test_a_handle_the_recordings_lack_is_named_at_once_and_when_run() -> None:
    reference, candidate = _rower(26.0, 1), _rower(26.0, 2)
    options = parse_options({"rowing": {"handle": "OAR"}})
    problems = unknown_labels(options, reference.labels, candidate.labels)
    assert [p.field for p in problems] == ["rowing.handle", "rowing.handle"]
    with pytest.raises(RowingNotApplicable, match="OAR"):
        analyse_with_curves(reference, candidate, options)
    named = parse_options({"rowing": {"handle": "handle"}})  # by match key
    assert unknown_labels(named, reference.labels, candidate.labels) == []


def test_under_auto_map_the_candidates_handle_is_the_marker_paired_with_the_reference_one() -> None:
    """A candidate whose handle no label names: auto_map pairs it by trajectory, rowing uses it."""
    synth = synth_rowing(strokes=8, stroke_rate_spm=30.0, rate_hz=RATE_HZ, seed=2)
    labels = tuple(
        "ERG.GRIP" if label == "HANDLE" else f"{label[0]}.{label[1:]}".lower()
        for label in synth.labels
    )
    candidate = Recording(
        positions_mm=synth.positions_mm,
        labels=labels,
        match_keys=match_keys(labels),
        rate_hz=RATE_HZ,
        first_frame=1,
        units="mm",
    )
    reference = _rower(24.0, seed=1)
    with pytest.raises(RowingNotApplicable, match="handle"):
        analyse_with_curves(reference, candidate, parse_options({"rowing": {}}))

    options = parse_options({"rowing": {}, "markers": {"auto_map": True}})
    result = analyse_with_curves(reference, candidate, options).result
    assert result.rowing is not None and result.markers is not None
    assert result.rowing.candidate.handle == "ERG.GRIP"
    assert result.rowing.candidate.stroke_rate_spm.mean == pytest.approx(30.0, abs=0.3)
    (by_trajectory,) = [p for p in result.markers.pairs if p.by == "trajectory"]
    assert (by_trajectory.reference, by_trajectory.candidate) == ("HANDLE", "ERG.GRIP")
    assert by_trajectory.confidence >= result.markers.confidence_threshold
    assert result.markers_compared == reference.markers == 14
