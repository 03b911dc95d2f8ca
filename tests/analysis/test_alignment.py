"""Must-shows 1 and 2 of issue 5 on real recordings: a time shift found, a rate difference undone.

Both compare a real file with a copy of itself made in the test, so the right
answer is known: the copy's lag, and the error linear interpolation makes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import analyse
from services.c3d.load import load_recording as load
from services.c3d.recording import Recording
from services.options import parse_options
from tests.conftest import CORPUS

GAIT_240HZ = CORPUS / "c3dio/tests/c3d_org_samples/sample_30/marche281.c3d"  # no gaps
TREADMILL = CORPUS / "gaitalytics/tests/treadmill_events.c3d"


def _delayed(recording: Recording, frames: int) -> Recording:
    """The same recording, its movement starting ``frames`` frames later.

    The capture began earlier and the markers are not yet seen: missing samples.
    """
    lead = np.full((frames, recording.markers, 3), np.nan)
    return dataclasses.replace(
        recording,
        positions_mm=np.concatenate([lead, recording.positions_mm]),
        first_frame=recording.first_frame - frames,
        events=tuple(dataclasses.replace(e, frame=e.frame + frames) for e in recording.events),
    )


def _trimmed(recording: Recording, frames: int) -> Recording:
    """The same recording, its first ``frames`` frames not captured."""
    return dataclasses.replace(
        recording,
        positions_mm=recording.positions_mm[frames:].copy(),
        first_frame=recording.first_frame + frames,
        events=tuple(dataclasses.replace(e, frame=e.frame - frames) for e in recording.events),
    )


def _run(reference: Recording, candidate: Recording, **options: Any) -> dict[str, Any]:
    return analyse(reference, candidate, parse_options(options)).to_dict()


@pytest.mark.parametrize("path", [TREADMILL, GAIT_240HZ], ids=lambda p: p.name)
def test_lag_finds_a_movement_starting_12_frames_later_and_r_is_1_on_the_overlap(
    path: Path, report: Callable[[str], None]
) -> None:
    reference = load(path)
    candidate = _delayed(reference, 12)

    default = _run(reference, candidate)
    aligned = _run(reference, candidate, time={"mode": "lag"})

    # Convention: candidate frame i + lag matches reference frame i.
    time = aligned["alignment"]["time"]
    assert time["lag_frames"] == 12
    assert time["lag_s"] == pytest.approx(12 / reference.rate_hz)
    assert aligned["frames_compared"] == reference.frames
    assert aligned["indicators"]["pearson"] == pytest.approx(1.0, abs=1e-12)
    assert aligned["indicators"]["mse"] == pytest.approx(0.0, abs=1e-18)
    # Frame by frame, each reference frame meets the candidate 12 frames earlier.
    r_default = default["indicators"]["pearson"]
    assert r_default < aligned["indicators"]["pearson"] - 1e-4
    assert default["indicators"]["mse"] > 1.0
    report(
        f"lag, {path.name}: 12 frames found; r {r_default:.6f} frame by frame, "
        f"{aligned['indicators']['pearson']:.12f} at the lag"
    )


@pytest.mark.parametrize("path", [TREADMILL, GAIT_240HZ], ids=lambda p: p.name)
def test_lag_is_negative_when_the_candidate_starts_earlier_in_the_movement(path: Path) -> None:
    reference = load(path)
    aligned = _run(reference, _trimmed(reference, 12), time={"mode": "lag"})
    assert aligned["alignment"]["time"]["lag_frames"] == -12
    assert aligned["indicators"]["pearson"] == pytest.approx(1.0, abs=1e-12)


def test_a_recording_decimated_to_half_its_rate_compares_within_the_interpolation_error() -> None:
    reference = load(GAIT_240HZ)
    assert reference.rate_hz == 240.0 and not np.isnan(reference.positions_mm).any()
    decimated = dataclasses.replace(
        reference, positions_mm=reference.positions_mm[::2].copy(), rate_hz=120.0
    )

    result = _run(reference, decimated)

    assert result["preprocessing"]["resampled"] == {"from_hz": 120.0, "to_hz": 240.0}
    # Back at 240 Hz, even frames are the decimated samples themselves and odd
    # frames the midpoint of their neighbours; the error at an odd frame is
    # exactly half the second difference, (x[k-1] + x[k+1]) / 2 - x[k]. So the
    # MSE is known in closed form, and bounded by (h^2 / 8 max|x''|)^2.
    x = reference.positions_mm
    n = 2 * (decimated.frames - 1) + 1
    odd = np.arange(1, n, 2)
    error = (x[odd - 1] + x[odd + 1]) / 2.0 - x[odd]
    expected_mse = float((error**2).sum() / (n * x.shape[1] * 3))
    assert result["frames_compared"] == n
    assert result["indicators"]["mse"] == pytest.approx(expected_mse, rel=1e-9)
    second_difference = np.abs(x[2:] - 2 * x[1:-1] + x[:-2]).max()
    assert result["indicators"]["mse"] <= (second_difference / 2.0) ** 2
    assert result["indicators"]["pearson"] > 0.9999

    # Without resampling, frame i of 120 Hz meets frame i of 240 Hz: far worse.
    unresampled = _run(reference, decimated, preprocess={"resample": False})
    assert unresampled["indicators"]["mse"] > 1000 * result["indicators"]["mse"]
    assert any("index by index" in w for w in unresampled["warnings"])
