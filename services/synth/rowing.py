"""Synthetic but plausible rowing-ergometer recordings, and writing them as C3D."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.c3d.labels import match_keys
from services.c3d.recording import Event, Recording
from services.c3d.write import write_c3d
from services.synth.body import Rower
from services.synth.errors import InvalidSynthOptions
from services.synth.gaps import occlusion_mask
from services.synth.kinematics import pose
from services.synth.perturb import Perturbation, arms_delay, displace, time_delay_s
from services.synth.stroke import DRIVE_FRACTION, DRIVE_FRACTION_RANGE, phases_at, plan_strokes

CATCH_LABEL = "Catch"
CATCH_CONTEXT = "General"
SUBJECT = "synthetic rower"
# Mean occlusion length: real marker dropouts on an ergometer last a fraction of a second.
MEAN_GAP_S = 0.15


@dataclass(frozen=True, slots=True, eq=False)
class SynthRecording:
    positions_mm: np.ndarray  # (frames, markers, 3) float64, NaN where occluded
    labels: tuple[str, ...]
    rate_hz: float
    events: tuple[Event, ...]  # one Catch per stroke started within the recording
    first_frame: int = 1

    @property
    def frames(self) -> int:
        return int(self.positions_mm.shape[0])

    def as_recording(self) -> Recording:
        """The recording as the reader would give it back from the written file (mm)."""
        return Recording(
            positions_mm=self.positions_mm,
            labels=self.labels,
            match_keys=match_keys(self.labels),
            rate_hz=self.rate_hz,
            first_frame=self.first_frame,
            units="mm",
            events=self.events,
        )


def _check(
    strokes: int,
    rate_hz: float,
    stroke_rate_spm: float,
    noise_mm: float,
    gap_fraction: float,
    variability: float,
    drive_fraction: float,
) -> None:
    if strokes < 1:
        raise InvalidSynthOptions(f"at least one stroke is needed, got {strokes}")
    if not (math.isfinite(rate_hz) and rate_hz >= 10.0):
        raise InvalidSynthOptions(f"the rate must be at least 10 Hz, got {rate_hz}")
    if not 10.0 <= stroke_rate_spm <= 60.0:
        raise InvalidSynthOptions(
            f"the stroke rate must be within 10..60 strokes/min, got {stroke_rate_spm}"
        )
    if not (math.isfinite(noise_mm) and noise_mm >= 0.0):
        raise InvalidSynthOptions(f"noise must be a non-negative number of mm, got {noise_mm}")
    if not 0.0 <= gap_fraction < 1.0:
        raise InvalidSynthOptions(f"the gap fraction must be within [0, 1), got {gap_fraction}")
    # Past ~0.1 the catch and finish postures can cross and the chain would break.
    if not 0.0 <= variability <= 0.1:
        raise InvalidSynthOptions(f"variability must be within 0..0.1, got {variability}")
    low, high = DRIVE_FRACTION_RANGE
    if not (math.isfinite(drive_fraction) and low <= drive_fraction <= high):
        raise InvalidSynthOptions(
            f"the drive fraction must be within {low}..{high} of the stroke, got {drive_fraction}"
        )


def synth_rowing(
    *,
    strokes: int = 10,
    rate_hz: float = 100.0,
    stroke_rate_spm: float = 28.0,
    noise_mm: float = 0.0,
    gap_fraction: float = 0.0,
    variability: float = 0.0,
    drive_fraction: float = DRIVE_FRACTION,
    perturbations: Sequence[Perturbation] = (),
    seed: int = 0,
    rower: Rower | None = None,
) -> SynthRecording:
    """A rower on an ergometer, ``strokes`` strokes at ``stroke_rate_spm``, sampled at ``rate_hz``.

    ``noise_mm`` is the SD of Gaussian noise added to every coordinate;
    ``gap_fraction`` of each marker's samples are missing, in contiguous runs;
    ``variability`` is the relative SD of each stroke's period and posture;
    ``drive_fraction`` is the drive's share of each stroke (drive:recovery =
    f : 1 - f).
    Deterministic for a given ``seed``. The stroke plan, the noise and the gaps
    come from independent streams of the seed and perturbations consume none, so
    the same seed with and without a perturbation differs by the perturbation only.
    """
    _check(strokes, rate_hz, stroke_rate_spm, noise_mm, gap_fraction, variability, drive_fraction)
    body = rower or Rower()
    chosen = tuple(perturbations)
    plan_rng, noise_rng, gap_rng = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
    )
    plan = plan_strokes(
        rower=body,
        strokes=strokes,
        stroke_rate_spm=stroke_rate_spm,
        variability=variability,
        rng=plan_rng,
    )
    frames = round(plan.duration_s * rate_hz)
    delay_s = time_delay_s(chosen)
    t_s = np.arange(frames) / rate_hz - delay_s
    phases = phases_at(
        t_s,
        plan=plan,
        rower=body,
        arms_delay=arms_delay(chosen),
        drive_fraction=drive_fraction,
    )
    positions, labels = pose(phases, body)
    positions = displace(positions, labels, chosen)

    if noise_mm > 0.0:
        positions += noise_rng.normal(0.0, noise_mm, positions.shape)
    if gap_fraction > 0.0:
        mask = occlusion_mask(
            frames=frames,
            markers=len(labels),
            fraction=gap_fraction,
            mean_run=MEAN_GAP_S * rate_hz,
            rng=gap_rng,
        )
        positions[mask] = np.nan

    catches = (round((start + delay_s) * rate_hz) for start in plan.starts_s)
    events = tuple(
        Event(label=CATCH_LABEL, context=CATCH_CONTEXT, time_s=frame / rate_hz, frame=frame)
        for frame in catches
        if 0 <= frame < frames
    )
    return SynthRecording(positions_mm=positions, labels=labels, rate_hz=rate_hz, events=events)


def write_synth(path: str | os.PathLike[str], synth: SynthRecording, *, units: str = "mm") -> None:
    """Write ``synth`` as a C3D file (float storage, POINT:UNITS ``units``)."""
    write_c3d(
        path,
        synth.positions_mm,
        synth.labels,
        synth.rate_hz,
        units=units,
        first_frame=synth.first_frame,
        events=synth.events,
        subjects=(SUBJECT,),
    )
