"""Deliberate differences to put into a synthetic recording, and their text form.

Text form (the CLI's ``--perturb``, repeatable):

* ``shift:MARKER:DX,DY,DZ`` move one marker (or ``ALL``) by a constant offset in
  mm: a misplaced marker, or a lab frame moved between sessions.
* ``delay:SECONDS`` the same rowing, started later (negative: earlier). The
  rower holds the catch outside the rowed part; the frame count is unchanged,
  so a frame-by-frame comparison sees a time offset.
* ``late-arms:FRACTION`` the arm pull starts later in the drive by FRACTION of
  the drive (negative: earlier, the "breaking the arms" fault). From -0.4 to 0.4.
* ``spikes:COUNT:MM[:alternate]`` the disturbance of the paper's Table 1: COUNT
  frames spread evenly through the recording have every coordinate of every
  marker increased by MM (``alternate``: +MM, -MM, +MM...).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.synth.errors import InvalidPerturbation
from services.synth.stroke import DRIVE_ARMS


@dataclass(frozen=True, slots=True)
class Shift:
    marker: str  # a label, or "ALL"
    offset_mm: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Delay:
    seconds: float


@dataclass(frozen=True, slots=True)
class LateArms:
    fraction: float


@dataclass(frozen=True, slots=True)
class Spikes:
    count: int
    amount_mm: float
    alternate: bool = False


Perturbation = Shift | Delay | LateArms | Spikes

LATE_ARMS_RANGE = (-0.4, 0.4)


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InvalidPerturbation(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise InvalidPerturbation(f"{what} must be finite, got {text!r}")
    return value


def parse_perturbation(text: str) -> Perturbation:
    """Parse the text form described in this module's docstring."""
    kind, _, rest = text.partition(":")
    parts = rest.split(":") if rest else []
    if kind == "shift" and len(parts) == 2:
        offsets = parts[1].split(",")
        if len(offsets) != 3:
            raise InvalidPerturbation(f"shift needs DX,DY,DZ in mm, got {parts[1]!r}")
        dx, dy, dz = (_number(o, "a shift") for o in offsets)
        return Shift(marker=parts[0], offset_mm=(dx, dy, dz))
    if kind == "delay" and len(parts) == 1:
        return Delay(seconds=_number(parts[0], "the delay"))
    if kind == "late-arms" and len(parts) == 1:
        fraction = _number(parts[0], "the late-arms fraction")
        low, high = LATE_ARMS_RANGE
        if not low <= fraction <= high:
            raise InvalidPerturbation(f"late-arms must be within {low}..{high}, got {fraction}")
        return LateArms(fraction=fraction)
    if kind == "spikes" and len(parts) in (2, 3):
        count = _number(parts[0], "the spike count")
        if count != int(count) or count < 1:
            raise InvalidPerturbation(f"the spike count must be a positive integer, got {parts[0]}")
        if len(parts) == 3 and parts[2] != "alternate":
            raise InvalidPerturbation(f"spikes takes 'alternate' or nothing, got {parts[2]!r}")
        return Spikes(
            count=int(count),
            amount_mm=_number(parts[1], "the spike size"),
            alternate=len(parts) == 3,
        )
    raise InvalidPerturbation(
        f"unknown perturbation {text!r}; expected shift:MARKER:DX,DY,DZ, delay:SECONDS, "
        "late-arms:FRACTION or spikes:COUNT:MM[:alternate]"
    )


def arms_delay(perturbations: tuple[Perturbation, ...]) -> float:
    """Total shift of the arm pull's start, as a fraction of the drive."""
    total = sum(p.fraction for p in perturbations if isinstance(p, LateArms))
    # The pull must start within the drive: before the catch the arms would
    # already be bent when the recovery delivers them straight.
    if not 0.0 <= DRIVE_ARMS[0] + total < DRIVE_ARMS[1]:
        raise InvalidPerturbation(f"the late-arms shifts add up to {total:g}, outside the drive")
    return total


def time_delay_s(perturbations: tuple[Perturbation, ...]) -> float:
    return sum(p.seconds for p in perturbations if isinstance(p, Delay))


def spike_frames(frames: int, count: int) -> np.ndarray:
    """``count`` frame indices spread evenly over ``frames``, centred in equal slices."""
    return np.floor((np.arange(count) + 0.5) * frames / count).astype(np.intp)


def displace(
    positions_mm: np.ndarray, labels: tuple[str, ...], perturbations: tuple[Perturbation, ...]
) -> np.ndarray:
    """Apply the shifts and spikes to ``(frames, markers, 3)`` positions; returns a copy."""
    out = positions_mm.copy()
    frames = out.shape[0]
    for p in perturbations:
        if isinstance(p, Shift):
            if p.marker == "ALL":
                out += np.asarray(p.offset_mm)
            elif p.marker in labels:
                out[:, labels.index(p.marker)] += np.asarray(p.offset_mm)
            else:
                raise InvalidPerturbation(
                    f"no marker {p.marker!r} to shift; markers are {', '.join(labels)} or ALL"
                )
        elif isinstance(p, Spikes):
            if p.count > frames:
                raise InvalidPerturbation(f"{p.count} spikes for {frames} frames")
            signs = np.ones(p.count)
            if p.alternate:
                signs[1::2] = -1.0
            out[spike_frames(frames, p.count)] += (signs * p.amount_mm)[:, None, None]
    return out
