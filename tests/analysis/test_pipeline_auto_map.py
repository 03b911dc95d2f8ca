"""``markers.auto_map`` in a comparison: a walk renamed to other conventions compares as itself.

The candidate is Walking_Hybrid_1_4 rewritten with its labels renamed and its
columns shuffled (as in ``test_marker_map``); a second rewrite with the same
shuffle and its own labels is what the renamed one must compare like.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.analysis.marker_map import CONFIDENCE_THRESHOLD
from services.analysis.pipeline import analyse
from services.analysis.selection import unknown_labels
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.c3d.write import write_c3d
from services.options import parse_options

SAMPLE_26 = "c3dio/tests/c3d_org_samples/sample_26"
SYNONYMS = {"R_ASIS": "RASI", "L_ASIS": "Left.ASIS", "R_HEEL": "RHEE", "L_HEEL": "LCAL"}


def _renamed(label: str) -> str:
    if label in SYNONYMS:
        return SYNONYMS[label]
    return label.lower().replace("_", ".")  # r.thigh.1, sacrum, l.mt.5


def _written(recording: Recording, labels: list[str], order: np.ndarray, path: Path) -> Recording:
    write_c3d(path, recording.positions_mm[:, order], labels, recording.rate_hz)
    return load_recording(path)


@pytest.fixture(scope="module")
def walks(
    corpus: Path, tmp_path_factory: pytest.TempPathFactory
) -> tuple[Recording, Recording, Recording, dict[str, str]]:
    """The reference, the candidate as itself and renamed (same shuffle), renamed -> truth."""
    reference = load_recording(corpus / SAMPLE_26 / "Walking_Hybrid_1_3.c3d")
    other = load_recording(corpus / SAMPLE_26 / "Walking_Hybrid_1_4.c3d")
    folder = tmp_path_factory.mktemp("auto-map")
    order = np.random.default_rng(5).permutation(other.markers)
    own = [other.labels[c] for c in order]
    renamed = [_renamed(label) for label in own]
    plain = _written(other, own, order, folder / "plain.c3d")
    moved = _written(other, renamed, order, folder / "renamed.c3d")
    return reference, plain, moved, dict(zip(renamed, own, strict=True))


def test_a_renamed_candidate_compares_as_itself_under_auto_map(
    walks: tuple[Recording, Recording, Recording, dict[str, str]],
) -> None:
    reference, plain, renamed, truth = walks
    # Without auto_map only the labels that agree but for case pair (SACRUM, sacrum).
    same = {label.casefold() for label in reference.labels} & {
        label.casefold() for label in renamed.labels
    }
    assert 0 < len(same) < 25
    assert analyse(reference, renamed, parse_options({})).markers_compared == len(same)

    mapped = analyse(reference, renamed, parse_options({"markers": {"auto_map": True}}))
    itself = analyse(reference, plain, parse_options({}))
    assert mapped.markers_compared == itself.markers_compared == reference.markers == 25
    assert mapped.markers is not None
    pairs = mapped.markers.pairs
    assert len(pairs) == 25
    assert all(truth[p.candidate] == p.reference for p in pairs)
    assert {p.reference for p in pairs if p.by == "synonym"} == set(SYNONYMS)
    by = {p.reference: p.by for p in pairs if p.reference not in SYNONYMS}
    assert {label for label, b in by.items() if b == "label"} == {
        label for label in by if label.casefold() in same
    }
    assert {b for label, b in by.items() if label.casefold() not in same} == {"name"}
    assert mapped.markers.confidence_threshold == CONFIDENCE_THRESHOLD
    assert mapped.markers.unpaired.candidate == [] and mapped.markers.ambiguous == []
    # The same samples compared: the same numbers, marker by marker.
    assert mapped.indicators.rmse == pytest.approx(itself.indicators.rmse, rel=1e-12)
    assert mapped.indicators.pearson == pytest.approx(itself.indicators.pearson, rel=1e-12)
    want = {m.label: m for m in itself.per_marker}
    for marker in mapped.per_marker:
        assert marker.rmse == pytest.approx(want[marker.label].rmse, rel=1e-12)
    # The result keeps the options as given, not the map it worked with.
    assert mapped.options.markers.auto_map is True and mapped.options.markers.map == {}


def test_an_explicit_map_entry_wins_over_the_automatic_pairing(
    walks: tuple[Recording, Recording, Recording, dict[str, str]],
) -> None:
    reference, _, renamed, _ = walks
    # A deliberate swap: the user says the reference's left heel is the right one.
    options = {"markers": {"auto_map": True, "map": {"L_HEEL": "RHEE", "R_HEEL": "LCAL"}}}
    result = analyse(reference, renamed, parse_options(options))
    assert result.markers is not None
    by_ref = {p.reference: p for p in result.markers.pairs}
    assert (by_ref["L_HEEL"].candidate, by_ref["L_HEEL"].by) == ("RHEE", "map")
    assert (by_ref["R_HEEL"].candidate, by_ref["R_HEEL"].by) == ("LCAL", "map")
    assert result.markers_compared == 25


def test_under_auto_map_a_cycle_marker_is_checked_in_the_reference_only(
    walks: tuple[Recording, Recording, Recording, dict[str, str]],
) -> None:
    reference, _, renamed, _ = walks
    raw = {"cycles": {"mode": "marker", "marker": "R_HEEL"}, "markers": {"auto_map": True}}
    assert unknown_labels(parse_options(raw), reference.labels, renamed.labels) == []
    without = {"cycles": {"mode": "marker", "marker": "R_HEEL"}}
    problems = unknown_labels(parse_options(without), reference.labels, renamed.labels)
    assert [p.field for p in problems] == ["cycles.marker"]
    # ... and the candidate's cycles come from its own name for that marker.
    result = analyse(reference, renamed, parse_options(raw))
    assert result.cycles is not None
    assert result.cycles.candidate.detail.marker == "RHEE"
