"""Markers named differently pair up: by name, by synonym, and by trajectory on real walks.

The candidate is a real recording (Walking_Hybrid_1_4 of the c3d.org samples)
rewritten as a C3D file with its labels changed and its columns shuffled; the
truth is the renaming the test made, so every pair can be checked.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from services.analysis.errors import OptionsNotApplicable
from services.analysis.marker_map import (
    CONFIDENCE_THRESHOLD,
    MarkerMapping,
    auto_map,
    auto_map_recordings,
    landmark_of,
    normalised_name,
    synonym_table,
)
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.c3d.write import write_c3d

SAMPLE_26 = "c3dio/tests/c3d_org_samples/sample_26"
SYDNEY = "c3d-parser/tests/data/Sydney/dynamic"

# Walking_Hybrid's labels in the Qualisys sports convention: synonyms where it
# has them (IAS, FCC, FM1, FM5, SACR), otherwise other separators and case.
QUALISYS = {
    "R_ASIS": "R_IAS",
    "L_ASIS": "L_IAS",
    "SACRUM": "SACR",
    "R_HEEL": "R_FCC",
    "L_HEEL": "L_FCC",
    "R_MT_1": "R_FM1",
    "L_MT_1": "L_FM1",
    "R_MT_5": "R_FM5",
    "L_MT_5": "L_FM5",
}
# ... and in the Plug-in Gait / IOR (Visual3D) spellings.
PIG_IOR = {
    "R_ASIS": "RASI",
    "L_ASIS": "Left.ASIS",
    "SACRUM": "SACR",
    "R_HEEL": "RHEE",
    "L_HEEL": "LCAL",
    "R_MT_1": "RFMH",
    "L_MT_1": "L-MH1",
    "R_MT_5": "RVM",
    "L_MT_5": "LMET5",
}


def _cluster_name(label: str, style: str) -> str:
    side, segment, number = label.split("_")
    if style == "qualisys":
        return f"{side.lower()}.{segment.lower()}.{number}"  # r.thigh.1
    return f"{side}{segment.capitalize()}-{number}"  # RThigh-1


@pytest.fixture(scope="module")
def walks(corpus: Path) -> tuple[Recording, Recording]:
    return (
        load_recording(corpus / SAMPLE_26 / "Walking_Hybrid_1_3.c3d"),
        load_recording(corpus / SAMPLE_26 / "Walking_Hybrid_1_4.c3d"),
    )


def _rewritten(
    recording: Recording, rename: Callable[[str], str], folder: Path, seed: int
) -> tuple[Recording, dict[str, str]]:
    """The recording as a new C3D file, labels renamed, columns shuffled; candidate -> truth."""
    order = np.random.default_rng(seed).permutation(recording.markers)
    labels = [rename(recording.labels[c]) for c in order]
    assert len(set(labels)) == len(labels)
    path = folder / f"rewritten-{seed}.c3d"
    write_c3d(path, recording.positions_mm[:, order], labels, recording.rate_hz)
    rewritten = load_recording(path)
    assert rewritten.labels == tuple(labels)
    return rewritten, {labels[k]: recording.labels[c] for k, c in enumerate(order)}


def _check(mapping: MarkerMapping, truth: dict[str, str]) -> tuple[int, list[str]]:
    """Correct kept pairs, and any wrong pair whose confidence reaches the threshold."""
    correct = sum(truth[p.candidate] == p.reference for p in mapping.pairs)
    confident_wrong = [
        f"{p.reference} -> {truth[p.candidate]} ({p.confidence:.2f})"
        for p in (*mapping.pairs, *mapping.ambiguous)
        if truth[p.candidate] != p.reference and p.confidence >= CONFIDENCE_THRESHOLD
    ]
    # Ambiguous guesses are never among the kept pairs.
    assert not {p.reference for p in mapping.ambiguous} & {p.reference for p in mapping.pairs}
    return correct, confident_wrong


@pytest.mark.parametrize("style", ["qualisys", "pig_ior"])
def test_a_walk_renamed_to_another_convention_pairs_completely_by_name(
    walks: tuple[Recording, Recording], tmp_path: Path, style: str
) -> None:
    reference, other = walks
    synonyms = QUALISYS if style == "qualisys" else PIG_IOR

    def rename(label: str) -> str:
        return synonyms.get(label) or _cluster_name(label, style)

    candidate, truth = _rewritten(other, rename, tmp_path, seed=3)
    mapping = auto_map_recordings(reference, candidate)
    assert len(mapping.pairs) == reference.markers == 25
    assert all(truth[p.candidate] == p.reference for p in mapping.pairs)
    by = {p.reference: p.by for p in mapping.pairs}
    assert {by[label] for label in synonyms} == {"synonym"}
    assert {b for label, b in by.items() if label not in synonyms} == {"name"}
    assert all(p.confidence == 1.0 for p in mapping.pairs)
    assert mapping.warnings == () and mapping.unpaired_candidate == ()


def _naive_correct_share(
    reference: Recording, candidate: Recording, truth: dict[str, str]
) -> float:
    """Hungarian on the distance between the markers' mean positions (the issue's baseline)."""
    ref_mean = np.nanmean(reference.positions_mm, axis=0)
    cand_mean = np.nanmean(candidate.positions_mm, axis=0)
    cost = np.linalg.norm(ref_mean[:, None] - cand_mean[None], axis=2)
    rows, columns = linear_sum_assignment(cost)
    hits = [
        truth[candidate.labels[int(c)]] == reference.labels[int(r)]
        for r, c in zip(rows, columns, strict=True)
    ]
    return sum(hits) / reference.markers


@pytest.mark.parametrize("direction", ["1_3 vs 1_4", "1_4 vs 1_3"])
def test_meaningless_labels_pair_by_trajectory_better_than_mean_positions(
    walks: tuple[Recording, Recording],
    tmp_path: Path,
    report: Callable[[str], None],
    direction: str,
) -> None:
    reference, other = walks if direction == "1_3 vs 1_4" else walks[::-1]
    names = iter(f"P{k:02d}" for k in range(100))
    candidate, truth = _rewritten(other, lambda _: next(names), tmp_path, seed=5)
    mapping = auto_map_recordings(reference, candidate)
    correct, confident_wrong = _check(mapping, truth)
    share = correct / reference.markers
    naive = _naive_correct_share(reference, candidate, truth)
    report(
        f"marker map, Walking_Hybrid {direction}, meaningless labels: {correct}/25 "
        f"({share:.0%}) paired correctly by trajectory, {len(mapping.ambiguous)} left out as "
        f"ambiguous, no wrong pair above confidence {CONFIDENCE_THRESHOLD}; "
        f"naive mean-position assignment: {naive:.0%}"
    )
    assert {p.by for p in mapping.pairs} == {"trajectory"}
    assert share >= 0.9
    assert confident_wrong == []
    assert share > naive
    # Each left-out guess is named in a warning.
    for guess in mapping.ambiguous:
        assert any(repr(guess.reference) in w for w in mapping.warnings)


def test_a_walk_the_other_way_in_a_lab_with_y_up_still_pairs(corpus: Path, tmp_path: Path) -> None:
    # Sydney trials 04 and 05 walk the walkway in opposite directions; the
    # candidate is also turned into a y-up lab frame. Only the 16 real markers.
    def markers(name: str) -> Recording:
        recording = load_recording(corpus / SYDNEY / name)
        keep = [c for c, label in enumerate(recording.labels) if c >= 36]
        assert recording.labels[36] == "LASI"
        return dataclasses.replace(
            recording,
            positions_mm=recording.positions_mm[:, keep],
            labels=tuple(recording.labels[c] for c in keep),
        )

    reference, other = markers("S4-AMGait04.c3d"), markers("S4-AMGait05.c3d")
    ref_heading = np.nanmean(np.diff(np.nanmean(reference.positions_mm, axis=1), axis=0), axis=0)
    other_heading = np.nanmean(np.diff(np.nanmean(other.positions_mm, axis=1), axis=0), axis=0)
    assert float(ref_heading @ other_heading) < 0.0  # they do walk opposite ways
    z_up_to_y_up = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    turned = dataclasses.replace(other, positions_mm=other.positions_mm @ z_up_to_y_up.T)
    names = iter(f"P{k:02d}" for k in range(100))
    candidate, truth = _rewritten(turned, lambda _: next(names), tmp_path, seed=8)
    mapping = auto_map_recordings(reference, candidate)
    correct, confident_wrong = _check(mapping, truth)
    assert correct >= 0.9 * 16 and confident_wrong == []


def test_markers_without_a_counterpart_are_not_forced_into_pairs(
    walks: tuple[Recording, Recording],
) -> None:
    reference, candidate = walks
    # The reference lacks R_SHANK_2, the candidate L_MT_5: neither has a partner.
    ref_keep = [c for c, label in enumerate(reference.labels) if label != "R_SHANK_2"]
    cand_keep = [c for c, label in enumerate(candidate.labels) if label != "L_MT_5"]
    cand_labels = [f"X{k}" for k in range(len(cand_keep))]
    truth = {cand_labels[k]: candidate.labels[c] for k, c in enumerate(cand_keep)}
    mapping = auto_map(
        reference.positions_mm[:, ref_keep],
        [reference.labels[c] for c in ref_keep],
        candidate.positions_mm[:, cand_keep],
        cand_labels,
    )
    kept = {p.reference: truth[p.candidate] for p in mapping.pairs}
    assert "L_MT_5" not in kept
    assert "R_SHANK_2" not in kept.values()
    assert all(ref == cand for ref, cand in kept.items())
    assert len(kept) >= 0.9 * 24


def test_explicit_map_entries_always_win(walks: tuple[Recording, Recording]) -> None:
    reference, candidate = walks
    # A deliberately crossed entry: the user says so, so it stands.
    mapping = auto_map_recordings(
        reference, candidate, explicit={"R_HEEL": "L_HEEL", "l_heel": "R_HEEL"}
    )
    pairs = {p.reference: p for p in mapping.pairs}
    assert (pairs["R_HEEL"].candidate, pairs["R_HEEL"].by) == ("L_HEEL", "map")
    assert (pairs["L_HEEL"].candidate, pairs["L_HEEL"].by) == ("R_HEEL", "map")
    assert {p.by for label, p in pairs.items() if label not in ("R_HEEL", "L_HEEL")} == {"label"}
    with pytest.raises(OptionsNotApplicable, match="'NOPE', which the candidate lacks"):
        auto_map_recordings(reference, candidate, explicit={"R_HEEL": "NOPE"})
    with pytest.raises(OptionsNotApplicable, match="twice"):
        auto_map_recordings(reference, candidate, explicit={"R_HEEL": "L_HEEL", "SACRUM": "L_HEEL"})


def test_the_issue_examples_read_as_one_landmark() -> None:
    asis = {landmark_of(label) for label in ("LASI", "L_ASIS", "L.ASIS", "LASIS", "LeftASIS")}
    assert asis == {("asis", "L")}
    assert {landmark_of(label) for label in ("RHEE", "R_HEEL", "RCAL", "heel_r")} == {("heel", "R")}
    assert landmark_of("RASI") == ("asis", "R") != landmark_of("LASI")
    assert landmark_of("Subject01:SACR") == ("sacrum", None)
    # A sided landmark without a side, or an unsided one with a side, is no reading.
    assert landmark_of("ASIS") is None and landmark_of("LSACR") is None
    assert landmark_of("R_THIGH_1") is None
    assert normalised_name("Ben:L_Thigh.1") == normalised_name("l-thigh 1") == "lthigh1"


def test_the_synonym_table_names_its_sources_and_gives_each_name_one_meaning() -> None:
    table = synonym_table()
    assert len(table) > 100
    sources = {s for landmark in table.values() for s in landmark.sources}
    assert sources == {"pig", "hh", "cast", "qtm"}
    assert all(landmark.sources for landmark in table.values())


def test_two_labels_naming_one_landmark_are_left_to_the_trajectories(
    walks: tuple[Recording, Recording],
) -> None:
    reference, candidate = walks
    # Both heels of the candidate read as the right heel: no synonym pair for it.
    labels = ["RHEE" if label == "R_HEEL" else label for label in candidate.labels]
    labels = ["RCAL" if label == "L_HEEL" else label for label in labels]
    mapping = auto_map(reference.positions_mm, reference.labels, candidate.positions_mm, labels)
    pairs = {p.reference: p for p in mapping.pairs}
    assert pairs["R_HEEL"].by == "trajectory" and pairs["R_HEEL"].candidate == "RHEE"
    assert pairs["L_HEEL"].by == "trajectory" and pairs["L_HEEL"].candidate == "RCAL"


def test_every_pair_of_the_five_walks_pairs_by_trajectory_without_a_confident_mistake(
    corpus: Path, report: Callable[[str], None]
) -> None:
    walks = {
        k: load_recording(corpus / SAMPLE_26 / f"Walking_Hybrid_1_{k}.c3d") for k in range(1, 6)
    }
    kept = correct = 0
    for i, j in itertools.combinations(walks, 2):
        reference, other = walks[i], walks[j]
        order = np.random.default_rng(10 * i + j).permutation(other.markers)
        labels = [f"P{k:02d}" for k in range(other.markers)]
        truth = {labels[k]: other.labels[c] for k, c in enumerate(order)}
        mapping = auto_map(
            reference.positions_mm, reference.labels, other.positions_mm[:, order], labels
        )
        right, confident_wrong = _check(mapping, truth)
        assert right >= 0.9 * reference.markers, (i, j)
        assert confident_wrong == [], (i, j)
        kept += len(mapping.pairs)
        correct += right
    report(
        f"marker map, the 10 pairs of Walking_Hybrid_1_1..1_5, meaningless labels: "
        f"{correct} of {10 * 25} pairs correct, {kept - correct} wrong kept"
    )


def test_a_single_frame_cannot_be_paired_by_trajectory_but_by_name_it_can() -> None:
    one = np.zeros((1, 2, 3))
    one[0, 1] = 100.0
    with pytest.raises(OptionsNotApplicable, match="at least 2 frames"):
        auto_map(one, ["A", "B"], one, ["X", "Y"])
    by_name = auto_map(one, ["LASI", "R_HEEL"], one, ["L_IAS", "rhee"])
    assert [(p.reference, p.candidate, p.by) for p in by_name.pairs] == [
        ("LASI", "L_IAS", "synonym"),
        ("R_HEEL", "rhee", "synonym"),
    ]
