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

from dataclasses import dataclass
from typing import Any, Final

import numpy as np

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


def translation_share(positions_mm: np.ndarray) -> float | None:
    """``share`` of the module docstring for ``(frames, markers, 3)``; None without variance.

    From per-channel sums in one pass over the samples (it runs in every comparison,
    the default one included): with p_mf the marker's presence, x0 = p x, and the
    centroid path c(f) = sum_m x0_mf / sum_m p_mf, each channel's
    sum_f p (x - c) = S1 - sum_f p c and sum_f p (x - c)^2 = S2 - 2 sum_f x0 c +
    sum_f p c^2, the sums over c being matrix products of p with c and c^2. Each
    channel's variance is S2 / n - (S1 / n)^2 over its n >= 2 present frames,
    the coordinates centred first on one of the recording's samples so that lab
    offsets of metres cost no digits.
    """
    x = np.asarray(positions_mm, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise ValueError(f"positions must have shape (frames, markers, 3), not {x.shape}")
    # A sample counts when all three coordinates are present (the three planes one by
    # one: 5x faster than isfinite(x).all(axis=2) on a recording's strided layout).
    present = np.isfinite(x[..., 0]) & np.isfinite(x[..., 1]) & np.isfinite(x[..., 2])
    count = present.sum(axis=0).astype(np.float64)
    usable = count >= 2
    if not usable.any():
        return None
    # Centred on one present sample: neither variance changes, the sums stay small.
    origin = x.reshape(-1, 3)[int(np.argmax(present.ravel()))]
    x0 = np.where(present[:, :, None], x - origin, 0.0)
    weight = present.astype(np.float64)
    per_frame = weight.sum(axis=1)
    # The per-frame sum over markers as a matrix product (10x a strided reduction).
    frame_sum = np.matmul(np.ones(x.shape[1]), x0)
    with np.errstate(invalid="ignore", divide="ignore"):
        path = np.where(per_frame[:, None] > 0, frame_sum / per_frame[:, None], 0.0)
    s1 = x0.sum(axis=0)
    s2 = np.einsum("fma,fma->ma", x0, x0)
    n = np.maximum(count, 1.0)[:, None]
    total = (s2 / n - (s1 / n) ** 2)[usable].sum()
    if not total > 0.0:
        return None
    d1 = s1 - weight.T @ path
    d2 = s2 - 2.0 * np.einsum("fma,fa->ma", x0, path) + weight.T @ (path**2)
    within = (d2 / n - (d1 / n) ** 2)[usable].sum()
    share = 1.0 - float(within) / float(total)
    return float(min(1.0, max(0.0, share)))


def progression(reference_mm: np.ndarray, candidate_mm: np.ndarray) -> Progression:
    """The two shares and whether either reaches ``DOMINANCE_SHARE``.

    Pass the samples the pooled r is computed on (paired markers, after the
    windows and the space alignment: the pipeline passes what its indicators
    correlate, so removing the centroid path, the remedy, also clears the flag),
    each ``(frames, markers, 3)``; a
    stack of cycles ``(cycles, points, markers, 3)`` can be passed reshaped to
    ``(cycles * points, markers, 3)``.
    """
    shares = (translation_share(reference_mm), translation_share(candidate_mm))
    dominates = any(s is not None and s >= DOMINANCE_SHARE for s in shares)
    return Progression(shares[0], shares[1], dominates)
