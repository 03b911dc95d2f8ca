"""Occlusions: samples missing in contiguous runs, as a marker hidden from the cameras."""

from __future__ import annotations

import numpy as np


def occlusion_mask(
    *, frames: int, markers: int, fraction: float, mean_run: float, rng: np.random.Generator
) -> np.ndarray:
    """Boolean ``(frames, markers)``, True where a sample is missing.

    Each marker misses ``round(fraction * frames)`` samples, in runs of
    geometrically distributed length (mean ``mean_run`` frames) placed at random
    without touching each other. Per-marker counts are exact, so the overall
    fraction is as asked up to rounding.
    """
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"gap fraction must be within 0..1, got {fraction}")
    mask = np.zeros((frames, markers), dtype=bool)
    missing = round(fraction * frames)
    if missing == 0:
        return mask
    for column in range(markers):
        runs = _run_lengths(missing, mean_run, rng)
        # Runs must be separated by at least one present sample, so at most
        # (present + 1) of them fit; merge neighbours until they do.
        present = frames - missing
        while len(runs) > present + 1:
            runs[0] += runs.pop()
        mask[:, column] = _place(runs, present, rng)
    return mask


def _run_lengths(total: int, mean_run: float, rng: np.random.Generator) -> list[int]:
    runs: list[int] = []
    left = total
    while left > 0:
        length = min(int(rng.geometric(1.0 / max(mean_run, 1.0))), left)
        runs.append(length)
        left -= length
    return runs


def _place(runs: list[int], present: int, rng: np.random.Generator) -> np.ndarray:
    """Interleave ``runs`` with ``present`` samples: one between runs, the rest at random."""
    slots = len(runs) + 1
    spare = present - (len(runs) - 1)
    between = rng.multinomial(spare, np.full(slots, 1.0 / slots))
    between[1:-1] += 1
    column: list[bool] = []
    for gap, run in zip(between, [*runs, 0], strict=True):
        column.extend([False] * int(gap))
        column.extend([True] * run)
    return np.array(column, dtype=bool)
