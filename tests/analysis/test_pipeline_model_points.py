"""Model points in a comparison: set aside by default, kept on request and by schema 1.

S4-AMGait03 and 07 of the Sydney set are Vicon Plug-in Gait trials: 16 markers
and 36 points of nine segment frames (``PELO PELA PELL PELP`` ... ``RTOP``).
The test names the frames itself and checks the default comparison against
the paper's own ``compare`` over the recordings without those columns.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from services.analysis.errors import OptionsNotApplicable
from services.analysis.pipeline import ALGORITHM_VERSION, analyse
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.indicators import compare
from services.options import parse_options

SYDNEY = "c3d-parser/tests/data/Sydney/dynamic"
# Plug-in Gait's nine segment frames in these files, each as O, A, L, P.
FRAMES = ("PEL", "LFE", "LTI", "LFO", "LTO", "RFE", "RTI", "RFO", "RTO")
FRAME_LABELS = {stem + letter for stem in FRAMES for letter in "OALP"}


@pytest.fixture(scope="module")
def gait(corpus: Path) -> tuple[Recording, Recording]:
    return (
        load_recording(corpus / SYDNEY / "S4-AMGait03.c3d"),
        load_recording(corpus / SYDNEY / "S4-AMGait07.c3d"),
    )


def _without(recording: Recording, labels: set[str]) -> Recording:
    keep = [c for c, label in enumerate(recording.labels) if label not in labels]
    return dataclasses.replace(
        recording,
        positions_mm=np.ascontiguousarray(recording.positions_mm[:, keep]),
        labels=tuple(recording.labels[c] for c in keep),
        match_keys=tuple(recording.match_keys[c] for c in keep),
    )


def test_the_default_compares_the_16_markers_and_sets_the_36_frame_points_aside(
    gait: tuple[Recording, Recording],
) -> None:
    reference, candidate = gait
    assert reference.markers == candidate.markers == 52
    result = analyse(reference, candidate, parse_options({}))

    assert result.algorithm_version == ALGORITHM_VERSION
    assert result.markers_compared == 16
    assert result.model_points_set_aside is not None
    assert result.model_points_set_aside.reference == 36
    assert result.model_points_set_aside.candidate == 36
    for side in (result.set_aside.reference, result.set_aside.candidate):
        assert set(side["model_point"]) == FRAME_LABELS
    assert {m.label for m in result.per_marker}.isdisjoint(FRAME_LABELS)
    # The recordings are described as read: 52 markers each, 36 of them set aside.
    assert result.reference.markers == result.candidate.markers == 52

    # The paper's comparison of what is left: the recordings without the frames.
    paper = compare(_without(reference, FRAME_LABELS), _without(candidate, FRAME_LABELS))
    assert result.frames_compared == paper.frames_compared
    assert result.indicators.pearson == pytest.approx(paper.pearson, rel=1e-11)
    assert result.indicators.rmse == pytest.approx(paper.rmse_mm, rel=1e-11)
    want = {m.label: m for m in paper.per_marker}
    for marker in result.per_marker:
        assert marker.rmse == pytest.approx(want[marker.label].rmse_mm, rel=1e-11)


@pytest.mark.parametrize(
    "raw", [{"markers": {"model_points": "keep"}}, {"schema_version": 1}], ids=["keep", "schema1"]
)
def test_keep_and_schema_1_compare_all_52_points_as_the_paper_did(
    gait: tuple[Recording, Recording], raw: dict[str, object]
) -> None:
    reference, candidate = gait
    result = analyse(reference, candidate, parse_options(raw))
    assert result.markers_compared == 52
    assert result.model_points_set_aside is None
    assert "model_point" not in result.set_aside.reference
    paper = compare(reference, candidate)
    assert result.indicators.rmse == pytest.approx(paper.rmse_mm, rel=1e-11)
    # The frames were what the paper ranked least similar: the rule is why the
    # default's worst marker is a real one.
    worst = max(result.per_marker, key=lambda m: m.rmse or 0.0)
    assert worst.label in FRAME_LABELS


def test_model_points_leave_before_any_other_step(gait: tuple[Recording, Recording]) -> None:
    """With other options too (not the paper's path) the frames are not compared."""
    reference, candidate = gait
    result = analyse(reference, candidate, parse_options({"space": {"mode": "rigid"}}))
    assert result.markers_compared == 16
    assert result.reference.markers == 52
    assert result.model_points_set_aside is not None
    assert result.model_points_set_aside.reference == 36
    # A subset naming a frame point is refused: it is no marker any more.
    with pytest.raises(OptionsNotApplicable, match=r"PELO.*model point.*keep"):
        analyse(reference, candidate, parse_options({"markers": {"subset": ["PELO", "LASI"]}}))
