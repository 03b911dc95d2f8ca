"""Plug-in Gait segment frames and centre-of-mass points are found, and nothing else is.

The corpus sweep defines "a file with such points" on its own terms (its own
name patterns, angles from cross products, shapes normalised by the largest
distance rather than the mean) and checks the module sets aside exactly those.
Labels of every file are read from the parameter section alone (the pure-Python
reader parses it without touching the frames); only files whose labels could
hold model points are read in full, so the sweep takes seconds.
"""

from __future__ import annotations

import csv
import re
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import c3d
import numpy as np
import pytest

from services.analysis.model_points import (
    find_model_points,
    frame_candidates,
    looks_like_a_frame,
    without_model_points,
)
from services.c3d.errors import C3DError
from services.c3d.load import load_recording, load_recording_with_fallback_reader
from services.c3d.recording import Recording

SYDNEY = "c3d-parser/tests/data/Sydney/dynamic/S4-AMGait03.c3d"
S4_MARKERS = [
    "LASI",
    "RASI",
    "LPSI",
    "RPSI",
    "LTHI",
    "LKNE",
    "LTIB",
    "LANK",
    "LHEE",
    "LTOE",
    "RTHI",
    "RKNE",
    "RTIB",
    "RANK",
    "RHEE",
    "RTOE",
]
S4_FRAMES = ["PEL", "LFE", "LTI", "LFO", "LTO", "RFE", "RTI", "RFO", "RTO"]

# The test's own reading of the rule, written independently of the module.
_FRAME_NAME = re.compile(r"^(?:(?P<prefix>[^:]*):)?(?P<stem>.+?)(?P<letter>[OALP])$", re.I)
_COM_NAME = re.compile(
    r"^(?:[^:]*:)?\s*(?:(?:centre|center)[ _.-]?of[ _.-]?(?:mass|gravity)|com|cog)"
    r"(?:[ _.-]?(?:floor|ground|proj|projection))?\s*$",
    re.I,
)


def _named_frames(labels: Sequence[str]) -> list[list[int]]:
    groups: dict[tuple[str, str], dict[str, list[int]]] = {}
    for column, label in enumerate(labels):
        match = _FRAME_NAME.match(label.strip())
        if match:
            key = ((match["prefix"] or "").strip().lower(), match["stem"].strip().lower())
            groups.setdefault(key, {}).setdefault(match["letter"].upper(), []).append(column)
    return [
        [letters[k][0] for k in "OALP"]
        for letters in groups.values()
        if all(len(letters.get(k, [])) == 1 for k in "OALP")
    ]


def _is_a_frame(points: np.ndarray) -> bool:
    """Arms within 10 degrees of square (median frame), shape within 12 % of the largest side."""
    q = points[np.isfinite(points).all(axis=(1, 2))]
    if len(q) == 0:
        return False
    arms = q[:, 1:] - q[:, :1]
    for a, b in ((0, 1), (0, 2), (1, 2)):
        sine = np.linalg.norm(np.cross(arms[:, a], arms[:, b]), axis=1)
        angle = np.degrees(np.arctan2(sine, (arms[:, a] * arms[:, b]).sum(axis=1)))
        if not 80.0 <= float(np.median(angle)) <= 100.0:
            return False
    upper = np.triu_indices(4, k=1)
    sides = np.sqrt(((q[:, :, None, :] - q[:, None, :, :]) ** 2).sum(axis=3))[:, *upper]
    shapes = sides / sides.max(axis=1, keepdims=True)
    low, high = np.quantile(shapes, [0.05, 0.95], axis=0)
    return bool(np.all(high - low <= 0.12))


def _expected_model_columns(recording: Recording) -> set[int]:
    columns = {
        c
        for group in _named_frames(recording.labels)
        if _is_a_frame(recording.positions_mm[:, group])
        for c in group
    }
    return columns | {c for c, label in enumerate(recording.labels) if _COM_NAME.match(label)}


def test_sydney_gait_has_36_of_its_52_points_as_segment_frames(corpus: Path) -> None:
    recording = load_recording(corpus / SYDNEY)
    assert recording.markers == 52
    points = find_model_points(recording.positions_mm, recording.labels)
    assert len(points) == 36
    assert {p.kind for p in points} == {"segment_frame"}
    assert sorted({p.group for p in points}) == sorted(S4_FRAMES)
    kept, taken = without_model_points(recording)
    assert taken == points
    assert kept.labels == tuple(S4_MARKERS)
    assert kept.match_keys == tuple(label.lower() for label in S4_MARKERS)
    columns = [recording.labels.index(label) for label in S4_MARKERS]
    np.testing.assert_array_equal(kept.positions_mm, recording.positions_mm[:, columns])
    assert {p.column for p in points} == _expected_model_columns(recording)


def test_a_rigid_marker_cluster_named_like_a_frame_stays_a_marker(corpus: Path) -> None:
    walk = load_recording(corpus / "c3dio/tests/c3d_org_samples/sample_26/Walking_Hybrid_1_3.c3d")
    renamed = {f"R_THIGH_{k}": f"RTHI{letter}" for k, letter in zip("1234", "OALP", strict=True)}
    labels = [renamed.get(label, label) for label in walk.labels]
    assert "RTHI" in frame_candidates(labels)  # the names alone would say frame
    assert find_model_points(walk.positions_mm, labels) == ()


def test_a_frame_with_a_bent_arm_or_no_samples_is_not_set_aside(corpus: Path) -> None:
    recording = load_recording(corpus / SYDNEY)
    pelvis = [recording.labels.index(f"PEL{k}") for k in "OALP"]
    frame = recording.positions_mm[:, pelvis]
    assert looks_like_a_frame(frame)
    bent = frame.copy()
    # Move A halfway towards L: the O->A arm now makes 45 degrees with O->L.
    bent[:, 1] = frame[:, 0] + (frame[:, 1] - frame[:, 0] + frame[:, 2] - frame[:, 0]) / 2.0
    assert not looks_like_a_frame(bent)
    assert not looks_like_a_frame(np.full_like(frame, np.nan))


def test_centre_of_mass_points_are_model_points(corpus: Path) -> None:
    recording = load_recording(corpus / "btkdata/Input/C3DSamples/PiG/PiG_Motion-FlatFoot-Full.c3d")
    points = find_model_points(recording.positions_mm, recording.labels)
    com = {p.label for p in points if p.kind == "centre_of_mass"}
    assert com == {"CentreOfMass", "CentreOfMassFloor"}
    # The floor projection is the centre of mass dropped to z = 0 (why it is model output).
    centre = recording.positions_mm[:, recording.labels.index("CentreOfMass")]
    floor = recording.positions_mm[:, recording.labels.index("CentreOfMassFloor")]
    both = np.isfinite(centre).all(axis=1) & np.isfinite(floor).all(axis=1)
    np.testing.assert_allclose(floor[both, :2], centre[both, :2], atol=1e-3)
    np.testing.assert_allclose(floor[both, 2], 0.0, atol=1e-3)
    assert {p.column for p in points} == _expected_model_columns(recording)


def _point_labels(path: Path) -> list[str] | None:
    """POINT:LABELS (and LABELS2...) from the parameter section, or None if it cannot be parsed."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            with open(path, "rb") as handle:
                return [label.strip() for label in c3d.Reader(handle).point_labels]
    except Exception:
        return None


def _could_hold_model_points(labels: Sequence[str]) -> bool:
    return bool(_named_frames(labels)) or any(_COM_NAME.match(label) for label in labels)


def test_no_file_without_model_points_loses_a_marker_to_the_rule(
    corpus: Path, report: Callable[[str], None]
) -> None:
    with open(corpus / "INDEX.tsv", newline="") as f:
        strict = {
            r["path"] for r in csv.DictReader(f, delimiter="\t") if r["loads_ezc3d"] == "strict"
        }
    files = sorted(p for p in corpus.rglob("*") if p.is_file() and p.suffix.lower() == ".c3d")
    swept = with_points = set_aside = 0
    skipped: list[str] = []
    for path in files:
        name = path.relative_to(corpus).as_posix()
        labels = _point_labels(path)
        recording: Recording | None = None
        if labels is None and name in strict:
            # The pure-Python reader cannot parse it but ezc3d can: read it in full.
            recording = _load(path, name in strict)
            labels = None if recording is None else list(recording.labels)
        if labels is None:
            skipped.append(name)
            continue
        swept += 1
        if not _could_hold_model_points(labels):
            # No name the rule could act on: nothing can be set aside, by construction.
            assert frame_candidates(labels) == {}, name
            assert not any(_COM_NAME.match(label) for label in labels), name
            continue
        recording = recording or _load(path, name in strict)
        if recording is None:
            skipped.append(name)
            continue
        found = {p.column for p in find_model_points(recording.positions_mm, recording.labels)}
        assert found == _expected_model_columns(recording), name
        with_points += bool(found)
        set_aside += len(found)
    report(
        f"model points sweep: {swept} files read ({len(skipped)} unreadable skipped), "
        f"{with_points} with model points, {set_aside} points set aside"
    )
    assert swept > 150 and with_points >= 40


def _load(path: Path, ezc3d_reads_it: bool) -> Recording | None:
    # ezc3d can hang on a corrupt file (the sandbox exists for that); files it
    # does not read strictly go through the pure-Python reader only.
    try:
        if ezc3d_reads_it:
            return load_recording(path)
        return load_recording_with_fallback_reader(path)
    except C3DError:
        return None


def test_a_recording_without_model_points_is_returned_as_is() -> None:
    labels = ("LASI", "RASI", "SACR")
    positions = np.random.default_rng(0).normal(size=(5, 3, 3))
    recording = Recording(
        positions_mm=positions,
        labels=labels,
        match_keys=tuple(label.lower() for label in labels),
        rate_hz=100.0,
        first_frame=1,
        units="mm",
    )
    kept, taken = without_model_points(recording)
    assert kept is recording and taken == ()
    with pytest.raises(ValueError, match="positions must be"):
        find_model_points(positions[:, :2], labels)
    # A prefixed, lower-case frame is one too.
    assert set(frame_candidates(["Ben:pelo", "Ben:pela", "Ben:pell", "Ben:pelp"])) == {"Ben:pel"}
