"""Reading real C3D files of many vendors into recordings."""

from __future__ import annotations

from pathlib import Path

import ezc3d
import numpy as np
import pytest

from services.c3d import read_c3d
from services.c3d.errors import UnknownUnits
from services.c3d.labels import match_keys
from services.c3d.units import MISSING_UNITS_WARNING, mm_per_unit

SAMPLE01 = "kineticstoolkit/data/c3d_test_suite/Sample01"
SYDNEY = "c3d-parser/tests/data/Sydney/dynamic"


def test_only_the_first_point_used_labels_apply(corpus: Path) -> None:
    rec = read_c3d(corpus / SAMPLE01 / "Eb015pi.c3d")
    # LABELS holds 48 entries for 26 points: the 22 spare ones must not appear.
    assert rec.markers == 26
    assert rec.positions_mm.shape == (450, 26, 3)
    assert rec.labels[:3] == ("RFT1", "RFT2", "RFT3")
    assert rec.labels[-1] == "pv4"


def test_labels_continue_in_labels2_past_255_points(corpus: Path) -> None:
    path = corpus / "opensim/OpenSim/Tests/shared/jogging.c3d"
    rec = read_c3d(path)
    raw = ezc3d.c3d(str(path))["parameters"]["POINT"]
    expected = [*raw["LABELS"]["value"], *raw["LABELS2"]["value"]][: raw["USED"]["value"][0]]
    assert len(expected) == 277
    kept = set(rec.labels) | {p.label for p in rec.set_aside}
    assert kept == {label.strip() for label in expected}
    assert rec.markers + len(rec.set_aside) == 277


def test_model_outputs_and_unlabelled_points_are_set_aside(corpus: Path) -> None:
    path = corpus / SYDNEY / "S4-AMGait03.c3d"
    rec = read_c3d(path)
    params = ezc3d.c3d(str(path))["parameters"]["POINT"]
    angles = {label.strip() for label in params["ANGLES"]["value"]}
    reasons = {p.label: p.reason for p in rec.set_aside}
    assert angles and all(reasons[a] == "angle" for a in angles)
    assert {reasons[f] for f in params["FORCES"]["value"]} == {"force"}
    assert not set(rec.labels) & (angles | set(params["MOMENTS"]["value"]))
    unlabelled = [label for label, reason in reasons.items() if reason == "unlabelled"]
    assert unlabelled and all(label.startswith("*") for label in unlabelled)
    assert rec.markers + len(rec.set_aside) == 97


def test_events_carry_stored_time_and_frame_index(corpus: Path) -> None:
    path = corpus / SYDNEY / "S4-AMGait03.c3d"
    rec = read_c3d(path)
    event = ezc3d.c3d(str(path))["parameters"]["EVENT"]
    times = event["TIMES"]["value"]
    stored = sorted(times[0] * 60 + times[1])
    assert [e.time_s for e in rec.events] == pytest.approx(stored)
    assert rec.first_frame == 152  # header word 4
    for e in rec.events:
        # Frame 1 of the capture is at t = 0, so index 0 is at (152 - 1) / 100 s.
        assert e.frame == round(e.time_s * 100.0) + 1 - 152
        assert 0 <= e.frame < rec.frames
        assert e.context in {"Left", "Right"}
    assert {e.label for e in rec.events} == {"Foot Strike", "Foot Off"}


def test_zero_triplets_are_gaps(corpus: Path) -> None:
    path = corpus / "c3dio/tests/c3d_org_samples/sample_26/Walking_Hybrid_1_4.c3d"
    rec = read_c3d(path)
    stored = ezc3d.c3d(str(path))["data"]["points"][:3]
    zeros = (stored == 0).all(axis=0).T  # (frames, points)
    assert zeros.mean() > 0.2  # Qualisys writes gaps as (0, 0, 0) here
    missing = np.isnan(rec.positions_mm).all(axis=2)
    np.testing.assert_array_equal(missing, zeros | np.isnan(stored).any(axis=0).T)


@pytest.mark.parametrize(
    ("relpath", "factor"),
    [
        ("btkdata/Input/C3DSamples/c3d.org/sample24/MotionMonitorC3D.c3d", 1000.0),  # "m"
        ("btkdata/Input/C3DSamples/c3d.org/sample15/FP1.C3D", 1000.0),  # "mete"
        (
            "c3dio/tests/c3d_org_samples/sample_00/Advanced Realtime Tracking GmbH/"
            "arthuman-sample.c3d",
            10.0,
        ),  # "cm"
    ],
)
def test_declared_units_are_converted_to_mm(corpus: Path, relpath: str, factor: float) -> None:
    path = corpus / relpath
    rec = read_c3d(path)
    stored = np.transpose(ezc3d.c3d(str(path))["data"]["points"][:3], (2, 1, 0))
    stored = stored[:, : rec.markers]
    both = np.isfinite(rec.positions_mm) & np.isfinite(stored)
    assert both.any()
    np.testing.assert_allclose(rec.positions_mm[both], stored[both] * factor, rtol=1e-12)


def test_missing_units_read_as_mm_with_a_warning(corpus: Path) -> None:
    rec = read_c3d(corpus / "btkdata/Input/C3DSamples/c3d.org/sample28/dynamic.C3D")
    assert rec.units == ""
    assert MISSING_UNITS_WARNING in rec.warnings


def test_unknown_units_are_an_error() -> None:
    with pytest.raises(UnknownUnits, match="furlong"):
        mm_per_unit("furlong")
    assert mm_per_unit(" Mete ") == (1000.0, None)


def test_subject_prefixes_are_stripped_for_matching(corpus: Path) -> None:
    rec = read_c3d(corpus / "c3dio/tests/c3d_org_samples/sample_03/gait-pig.c3d")
    assert rec.labels[0] == "A22:RKNE"
    assert rec.match_keys[0] == "rkne"


def test_match_keys_keep_prefixes_only_where_stripping_collides() -> None:
    keys = match_keys(["Ann:LASI", "Ben:LASI", "Ann:RASI ", " lasi", "LASI", "C7"])
    assert keys == ("ann:lasi", "ben:lasi", "rasi", "lasi", "lasi#2", "c7")


def test_mips_file_is_read_by_the_fallback_reader_like_its_intel_twin(corpus: Path) -> None:
    mips = read_c3d(corpus / "btkdata/Input/C3DSamples/c3d.org/sample01/Eb015si.c3d")
    intel = read_c3d(corpus / SAMPLE01 / "Eb015pi.c3d")
    assert mips.info.reader == "c3d" and mips.info.processor == "mips"
    assert intel.info.reader == "ezc3d" and intel.info.processor == "intel"
    assert mips.labels == intel.labels
    np.testing.assert_array_equal(np.isnan(mips.positions_mm), np.isnan(intel.positions_mm))
    valid = np.isfinite(intel.positions_mm)
    # Both are 16-bit integers with the same scale: equal to the float rounding.
    np.testing.assert_allclose(mips.positions_mm[valid], intel.positions_mm[valid], atol=1e-3)


def test_metadata_is_kept(corpus: Path) -> None:
    rec = read_c3d(corpus / SYDNEY / "S4-AMGait03.c3d")
    assert rec.info.manufacturer == "Vicon"
    assert rec.info.software == "Vicon Nexus"
    assert rec.info.software_version == "2.12.1.133760h"
    assert rec.info.subjects == ("S4-AM",)
    assert rec.info.analog_channels == 38
    assert rec.info.analog_rate_hz == 1000.0
    assert rec.rate_hz == 100.0


def _median_step_mm(positions: np.ndarray) -> float:
    """Median distance a marker moves between consecutive frames."""
    return float(np.nanmedian(np.linalg.norm(np.diff(positions, axis=0), axis=2)))


@pytest.mark.parametrize(
    "relpath",
    [
        "btkdata/Input/C3DSamples/c3d.org/sample28/dynamic.C3D",
        "btkdata/Input/C3DSamples/others/561xxa01_anonym.C3D",
    ],
)
def test_files_ezc3d_would_read_with_the_wrong_frame_size_go_to_the_fallback(
    corpus: Path, relpath: str
) -> None:
    # ANALOG:USED is 0 but the header declares analog samples in every frame:
    # ezc3d strides by the parameters and reads frames from the wrong offsets.
    path = corpus / relpath
    misread = np.transpose(ezc3d.c3d(str(path))["data"]["points"][:3], (2, 1, 0))
    assert _median_step_mm(misread) > 100.0
    rec = read_c3d(path)
    assert rec.info.reader == "c3d"
    assert any("only the header's layout fits the data" in w for w in rec.warnings)
    # Walking at 100 Hz (about 1.4 m/s): centimetres between frames, not metres.
    assert _median_step_mm(rec.positions_mm) < 30.0
