"""Whether the common translation of all markers dominates the pooled Pearson r.

Walking overground, every marker moves metres forward together, and the
paper's pooled r (one correlation over all channels) is then 0.995-0.9999 for
any two walks, however their limbs move: the shared forward path dominates
every sum. The rule here measures how much of a recording's pooled variance
that common path explains.

For a recording ``x`` ``(frames, markers, 3)``, with the centroid path
``c(f)`` the mean of the markers present at frame f
(``spatial.remove_centroid_path``), and variances taken per channel (marker m,
axis a) over the frames where the marker is present:

    V_total  = sum_m,a var_f x_ma(f)
    V_within = sum_m,a var_f (x_ma(f) - c_a(f))
    share    = 1 - V_within / V_total

With no gaps this is exactly the share of the pooled variance in the common
translation: x_m = c + d_m with sum_m d_m = 0, so the cross terms cancel and
V_total = M sum_a var c_a + V_within. (With gaps the centroid moves when a
marker drops out, and ``share`` is the same formula on the samples present;
it is clipped to [0, 1].)

**The rule:** the warning fires when ``share >= DOMINANCE_SHARE`` (0.9) in the
reference or in the candidate: nine tenths of what r correlates is then the
path both take, not how the body moves about it. Removing the centroid path
(``"space": {"mode": "translation", "translation": "centroid_path"}``) takes
that share out. A treadmill walk in place has a share of a few per cent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from services.indicators.kernel import centroid_sums

DOMINANCE_SHARE: Final = 0.9
REMEDY: Final = {"space": {"mode": "translation", "translation": "centroid_path"}}


@dataclass(frozen=True, slots=True)
class Progression:
    """The share of each recording's pooled variance in the common translation, and the flag."""

    reference_share: float | None
    candidate_share: float | None
    dominates: bool
    threshold: float = DOMINANCE_SHARE

    def to_dict(self) -> dict[str, Any]:
        return {
            "reference_share": self.reference_share,
            "candidate_share": self.candidate_share,
            "threshold": self.threshold,
            "dominates": self.dominates,
        }

    def warning(self) -> str | None:
        """The result's warning text, or None when the translation does not dominate."""
        if not self.dominates:
            return None
        shares = [s for s in (self.reference_share, self.candidate_share) if s is not None]
        return (
            f"The common translation of all markers explains {max(shares):.0%} of a recording's "
            "pooled variance, so the pooled r mostly measures that shared path (e.g. walking "
            'forward), not the movement about it. Use "space": {"mode": "translation", '
            '"translation": "centroid_path"} to remove it.'
        )


def translation_share(
    positions_mm: np.ndarray, *, columns: np.ndarray | None = None, frames: int | None = None
) -> float | None:
    """``share`` of the module docstring for ``(frames, markers, 3)``; None without variance.

    Of the columns ``columns`` (None: all) over the first ``frames`` frames
    (None: all), read in place. From one pass over the samples
    (``kernel.centroid_sums``: it runs in every comparison, the default one
    included): each channel's variance is S2 / n - (S1 / n)^2 over its n >= 2
    present frames, of x and of x - c, each taken about its value at the
    channel's first present frame, so that lab offsets of metres cost no digits
    and a channel that never moves has a variance of exactly 0. None too when
    the coordinates overflow the sums.
    """
    found = centroid_sums(positions_mm, columns, frames)
    usable = found.counts >= 2
    if not usable.any():
        return None
    n = np.where(usable, found.counts, 1).astype(np.float64)[:, None]
    with np.errstate(invalid="ignore", over="ignore"):
        mean = found.sums_mm2[0::2] / n  # (2, markers, 3): of t, of e
        variance = found.sums_mm2[1::2] / n - mean * mean
    variance[:, ~usable] = 0.0
    total, within = (float(v) for v in variance.reshape(2, -1).sum(axis=1))
    if not (total > 0.0 and math.isfinite(total) and math.isfinite(within)):
        return None
    share = 1.0 - within / total
    return min(1.0, max(0.0, share))


def progression(
    reference_mm: np.ndarray,
    candidate_mm: np.ndarray,
    *,
    reference_columns: np.ndarray | None = None,
    candidate_columns: np.ndarray | None = None,
    frames: int | None = None,
) -> Progression:
    """The two shares and whether either reaches ``DOMINANCE_SHARE``.

    Pass the samples the pooled r is computed on (paired markers, after the
    windows and the space alignment: the pipeline passes what its indicators
    correlate, so removing the centroid path, the remedy, also clears the flag),
    each ``(frames, markers, 3)``, or whole recordings with their paired
    ``*_columns`` and the ``frames`` compared (read in place, as the kernel
    reads them); a stack of cycles ``(cycles, points, markers, 3)`` can be
    passed reshaped to ``(cycles * points, markers, 3)``.
    """
    shares = (
        translation_share(reference_mm, columns=reference_columns, frames=frames),
        translation_share(candidate_mm, columns=candidate_columns, frames=frames),
    )
    dominates = any(s is not None and s >= DOMINANCE_SHARE for s in shares)
    return Progression(shares[0], shares[1], dominates)
