"""A real in-place cyclic recording cut in two: the treadmill halves of issue 14's checks.

``gaitalytics/tests/treadmill_events.c3d`` (100 Hz, 12 s, 11 right foot strikes):
its first half is the reference and its second half the candidate, each cut by
the pipeline's own window and split into its cycles by its own events.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.analysis.cycles import Cycle, cycles_from_events, normalise_cycles
from services.analysis.selection import apply_window
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.options import WindowOptions
from tests.conftest import CORPUS

TREADMILL = CORPUS / "gaitalytics/tests/treadmill_events.c3d"


@dataclass(frozen=True, slots=True)
class Half:
    recording: Recording
    cycles: tuple[Cycle, ...]

    def stack(self, positions_mm: np.ndarray | None = None) -> np.ndarray:
        """``(cycles, 101, markers, 3)``, of the half's positions or of ``positions_mm``."""
        source = self.recording.positions_mm if positions_mm is None else positions_mm
        return normalise_cycles(source, self.cycles)


def treadmill_halves() -> tuple[Half, Half]:
    whole = load_recording(TREADMILL)
    middle_s = (whole.frames // 2) / whole.rate_hz
    halves: list[Half] = []
    context: str | None = None
    for window in (
        WindowOptions(end_s=middle_s - 1 / whole.rate_hz),
        WindowOptions(start_s=middle_s),
    ):
        cut, _ = apply_window(whole, window, "half")
        # The candidate is cut at the reference's side, as the pipeline does: each
        # half alone may have more left than right strikes, half a cycle apart.
        found = cycles_from_events(cut, context=context)
        context = str(found.detail["context"])
        halves.append(Half(cut, found.cycles))
    return halves[0], halves[1]


def hann_bump(
    recording: Recording,
    cycles: tuple[Cycle, ...],
    column: int,
    axis: int,
    peak_mm: float,
    start_pct: float,
    end_pct: float,
) -> np.ndarray:
    """A copy of the positions with a Hann window of height ``peak_mm`` added to one
    coordinate over ``start_pct..end_pct`` of every cycle (0 at both ends, peak midway)."""
    out = recording.positions_mm.copy()
    for cycle in cycles:
        frames = np.arange(cycle.start, cycle.end + 1)
        pct = 100.0 * (frames - cycle.start) / (cycle.end - cycle.start)
        s = (pct - start_pct) / (end_pct - start_pct)
        inside = (s >= 0.0) & (s <= 1.0)
        out[frames[inside], column, axis] += peak_mm * 0.5 * (1.0 - np.cos(2.0 * np.pi * s[inside]))
    return out


# What must-show 3 of issue 14 puts into the candidate, and takes back out.
OFFSET_MM = np.array([5.0, -3.0, 10.0])


def scaled(positions: np.ndarray, gain: float) -> np.ndarray:
    """Each coordinate scaled by ``gain`` about its mean over the recording."""
    mean = np.nanmean(positions, axis=0)
    out: np.ndarray = mean + gain * (positions - mean)
    return out


def delayed(positions: np.ndarray, frames: float) -> np.ndarray:
    """The data ``frames`` later (a fraction of a frame by linear interpolation); events kept."""
    t = np.arange(positions.shape[0], dtype=float)
    out = np.empty_like(positions)
    for m in range(positions.shape[1]):
        for a in range(3):
            out[:, m, a] = np.interp(t - frames, t, positions[:, m, a])
    return out
