"""Files written by ``write_c3d`` hold what was asked, as any C3D reader sees it (ezc3d here)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import ezc3d
import numpy as np
import pytest

from services.c3d.recording import Event
from services.c3d.write import C3DWriteError, write_c3d

LABELS = ["LASI", "RASI", "LPSI", "RPSI"]
EVENTS = [
    Event(label="Foot Strike", context="Left", time_s=0.52, frame=0),
    Event(label="Foot Off", context="Right", time_s=61.25, frame=0),
]


def _positions(frames: int = 120) -> np.ndarray:
    rng = np.random.default_rng(11)
    positions = rng.normal(0.0, 600.0, (frames, len(LABELS), 3))
    positions[10:25, 1] = np.nan  # an occlusion
    positions[40, 2, 1] = np.nan  # one axis missing: the whole sample is missing
    return positions


def _read(path: Path) -> tuple[Any, np.ndarray]:
    """ezc3d's view of ``path`` and its points as ``(frames, markers, 3)``."""
    c = ezc3d.c3d(str(path))
    return c, np.transpose(c["data"]["points"][:3], (2, 1, 0))


def _as_stored(positions_mm: np.ndarray, mm_per_unit: float = 1.0) -> np.ndarray:
    """What float storage keeps: float32 values, missing samples NaN on every axis."""
    stored = (positions_mm / mm_per_unit).astype(np.float32).astype(np.float64)
    stored[np.isnan(positions_mm).any(axis=2)] = np.nan
    return stored


def test_round_trip_keeps_values_gaps_labels_rate_and_events(tmp_path: Path) -> None:
    positions = _positions()
    path = tmp_path / "trial.c3d"
    write_c3d(path, positions, LABELS, 150.0, first_frame=7, events=EVENTS, subjects=["Ann"])

    c, points = _read(path)
    np.testing.assert_array_equal(points, _as_stored(positions))
    params = c["parameters"]
    assert params["POINT"]["LABELS"]["value"] == LABELS
    assert params["POINT"]["UNITS"]["value"] == ["mm"]
    assert params["POINT"]["RATE"]["value"][0] == 150.0
    assert params["POINT"]["SCALE"]["value"][0] < 0  # float storage
    # ezc3d holds the header's first frame 0-based.
    assert c["header"]["points"]["first_frame"] == 6
    assert params["SUBJECTS"]["NAMES"]["value"] == ["Ann"]
    assert params["MANUFACTURER"]["COMPANY"]["value"] == ["c3dsim"]


def test_missing_samples_are_flagged_with_a_negative_residual(tmp_path: Path) -> None:
    positions = _positions()
    path = tmp_path / "gaps.c3d"
    write_c3d(path, positions, LABELS, 100.0)
    c, _ = _read(path)
    residuals = c["data"]["meta_points"]["residuals"][0].T  # (frames, markers)
    missing = np.isnan(positions).any(axis=2)
    assert (residuals[missing] == -1.0).all()
    assert (residuals[~missing] >= 0.0).all()


def test_events_are_stored_as_minutes_and_seconds(tmp_path: Path) -> None:
    path = tmp_path / "events.c3d"
    write_c3d(path, _positions(), LABELS, 100.0, events=EVENTS)
    event = ezc3d.c3d(str(path))["parameters"]["EVENT"]
    assert event["USED"]["value"][0] == 2
    assert event["LABELS"]["value"] == ["Foot Strike", "Foot Off"]
    assert event["CONTEXTS"]["value"] == ["Left", "Right"]
    times = event["TIMES"]["value"]  # (2, events): minutes row, seconds row
    np.testing.assert_allclose(times[0], [0.0, 1.0])
    np.testing.assert_allclose(times[1], [0.52, 1.25], rtol=1e-6)


@pytest.mark.parametrize(("units", "mm_per_unit"), [("m", 1000.0), ("cm", 10.0)])
def test_a_file_written_in_metres_holds_metres(
    tmp_path: Path, units: str, mm_per_unit: float
) -> None:
    positions = _positions()
    path = tmp_path / f"in-{units}.c3d"
    write_c3d(path, positions, LABELS, 100.0, units=units)
    c, points = _read(path)
    assert c["parameters"]["POINT"]["UNITS"]["value"] == [units]
    np.testing.assert_array_equal(points, _as_stored(positions, mm_per_unit))


def test_the_exact_path_is_written_and_nothing_else(tmp_path: Path) -> None:
    # ezc3d alone would write "trial.bin.c3d".
    path = tmp_path / "trial.bin"
    write_c3d(path, _positions(), LABELS, 100.0)
    assert [p.name for p in tmp_path.iterdir()] == ["trial.bin"]
    _, points = _read(path)
    assert points.shape == (120, 4, 3)


def test_manufacturer_can_be_left_out(tmp_path: Path) -> None:
    path = tmp_path / "anonymous.c3d"
    write_c3d(path, _positions(), LABELS, 100.0, manufacturer=None)
    assert "MANUFACTURER" not in ezc3d.c3d(str(path))["parameters"]


@pytest.mark.parametrize(
    ("positions", "labels", "kwargs"),
    [
        (np.zeros((10, 4, 3)), LABELS, {"units": "inch"}),
        (np.zeros((10, 4, 3)), LABELS[:3], {}),
        (np.zeros((10, 4)), LABELS, {}),
        (np.zeros((0, 4, 3)), LABELS, {}),
        (np.zeros((10, 4, 3)), LABELS, {"first_frame": 0}),
        (np.full((10, 4, 3), np.inf), LABELS, {}),
        # ezc3d would silently keep only the first 65535 frames.
        (np.zeros((65536, 1, 3)), ["A"], {}),
    ],
    ids=["units", "labels", "shape", "no-frames", "first-frame", "infinite", "too-long"],
)
def test_what_cannot_be_written_is_refused(
    tmp_path: Path, positions: np.ndarray, labels: list[str], kwargs: dict[str, Any]
) -> None:
    with pytest.raises(C3DWriteError):
        write_c3d(tmp_path / "refused.c3d", positions, labels, 100.0, **kwargs)
    assert list(tmp_path.iterdir()) == []
