"""The indicators at every level (pooled, per axis, per marker, per marker and axis) from the sums.

Each level is the same two formulas applied to sums taken over a different set
of samples, so all levels are laid side by side in one flat vector and computed
at once (m matched markers):

* ``[0, 3m)``: marker j, axis a at ``3j + a``;
* ``[3m, 4m)``: marker j over its 3 axes;
* ``[4m, 4m + 3)``: axis a over every marker;
* ``4m + 3``: everything pooled.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from services.indicators.kernel import MarkerSums
from services.indicators.result import AXES, AxisIndicators, MarkerIndicators

NO_FRAMES = "no frame where the marker is present in both recordings"
OVERFLOW = "too large for float64 (the coordinates overflow the sums)"


def pearson(cross_mm2: np.ndarray, ref_sq_mm2: np.ndarray, cand_sq_mm2: np.ndarray) -> np.ndarray:
    """r = C_xy / sqrt(C_xx C_yy), elementwise.

    The C's are centred sums (mm²) over the same samples, any one shape. NaN
    where C_xx or C_yy is 0 (r = 0/0), and where a sum overflowed to inf (rather
    than a silent 0 from x / inf). Clipped to [-1, 1], which only ever removes
    rounding (1 + 2e-16).
    """
    with np.errstate(all="ignore"):
        product = ref_sq_mm2 * cand_sq_mm2
        denominator = np.sqrt(product)
        # The product can underflow to 0 or overflow to inf where neither
        # factor does; the factored square root cannot.
        lost = (product == 0.0) | np.isinf(product)
        if lost.any():
            denominator = np.where(lost, np.sqrt(ref_sq_mm2) * np.sqrt(cand_sq_mm2), denominator)
        r = cross_mm2 / denominator
        defined = (ref_sq_mm2 > 0.0) & (cand_sq_mm2 > 0.0) & np.isfinite(r)
        defined &= np.isfinite(ref_sq_mm2) & np.isfinite(cand_sq_mm2)
        return np.where(defined, np.clip(r, -1.0, 1.0), np.nan)


def mean_squared_error(sq_diff_mm2: np.ndarray, values: np.ndarray) -> np.ndarray:
    """MSE = E / V (mm²), elementwise; NaN where V = 0.

    E = Σ (x - y)² (mm²), V = the number of values summed (counted samples x axes).
    """
    with np.errstate(all="ignore"):
        return np.where(values > 0, sq_diff_mm2 / np.maximum(values, 1), np.nan)


@dataclass(frozen=True, slots=True)
class Breakdown:
    pearson: float | None
    mse_mm2: float | None
    rmse_mm: float | None
    per_axis: tuple[AxisIndicators, AxisIndicators, AxisIndicators]
    per_marker: tuple[MarkerIndicators, ...]
    undefined: Mapping[str, str]  # pooled level: "pearson", "per_axis.x.pearson"... -> reason


def breakdown(sums: MarkerSums, labels: tuple[str, ...]) -> Breakdown:
    """Every level's r, MSE and RMSE, None with a reason wherever the data leave one undefined.

    ``labels``: the display labels of the matched markers, in the order of ``sums``.
    Per-marker r uses that marker's sums over its 3 axes, per-axis r that
    axis's sums over all markers, pooled r all of them.
    """
    m = len(labels)
    counts = sums.counts
    total = int(counts.sum())
    stacked = sums.sums_mm2  # (4, m, 3): E, C_xy, C_xx, C_yy
    e, cross, ref_sq, cand_sq = np.concatenate(
        (
            stacked.reshape(4, 3 * m),
            stacked.sum(axis=2),
            stacked.sum(axis=1),
            stacked.sum(axis=(1, 2))[:, None],
        ),
        axis=1,
    )
    # Frames counted at each level, and values summed (frames x axes) for the MSE.
    per_axis_counts = np.repeat(counts, 3)
    frames = np.concatenate((per_axis_counts, counts, [total] * 4))
    values = np.concatenate((per_axis_counts, 3 * counts, [total] * 3, [3 * total]))
    r_all = pearson(cross, ref_sq, cand_sq)
    mse_all = mean_squared_error(e, values)
    with np.errstate(all="ignore"):
        rmse_all = np.sqrt(mse_all)
    r_ok = np.isfinite(r_all)
    mse_ok = np.isfinite(mse_all)
    r = _none_where(r_all, r_ok)
    mse = _none_where(mse_all, mse_ok)
    rmse = _none_where(rmse_all, mse_ok)

    ok = r_ok & mse_ok
    explain = _Explainer(frames, ref_sq == 0.0, cand_sq == 0.0, r_ok, mse_ok)
    marker_ok = (ok[: 3 * m].reshape(m, 3).all(axis=1) & ok[3 * m : 4 * m]).tolist()
    frames_of = counts.tolist()
    per_marker = tuple(
        MarkerIndicators(
            label,
            frames_of[j],
            r[3 * m + j],
            mse[3 * m + j],
            rmse[3 * m + j],
            (r[3 * j], r[3 * j + 1], r[3 * j + 2]),
            (mse[3 * j], mse[3 * j + 1], mse[3 * j + 2]),
            _DEFINED if marker_ok[j] else explain.marker(j, m),
        )
        for j, label in enumerate(labels)
    )
    p = 4 * m
    return Breakdown(
        pearson=r[p + 3],
        mse_mm2=mse[p + 3],
        rmse_mm=rmse[p + 3],
        per_axis=(
            AxisIndicators(r[p], mse[p], rmse[p]),
            AxisIndicators(r[p + 1], mse[p + 1], rmse[p + 1]),
            AxisIndicators(r[p + 2], mse[p + 2], rmse[p + 2]),
        ),
        per_marker=per_marker,
        undefined=_DEFINED if ok[p:].all() else explain.pooled(m),
    )


_DEFINED: Mapping[str, str] = MappingProxyType({})


def _none_where(values: np.ndarray, ok: np.ndarray) -> list[float | None]:
    found: list[float | None] = values.tolist()
    if not ok.all():
        for i in np.flatnonzero(~ok).tolist():
            found[i] = None
    return found


@dataclass(frozen=True, slots=True)
class _Explainer:
    """Why an entry of the flat vector is undefined; consulted only off the common path.

    Each field is a flat vector over every level (see the module docstring).
    """

    frames: np.ndarray  # frames counted
    ref_flat: np.ndarray  # C_xx == 0
    cand_flat: np.ndarray  # C_yy == 0
    r_ok: np.ndarray
    mse_ok: np.ndarray

    def marker(self, j: int, m: int) -> dict[str, str]:
        undefined = self._entry(3 * m + j, pooled=False, prefix="", axis="", rmse=True)
        for a, name in enumerate(AXES):
            prefix = f"per_axis.{name}."
            undefined |= self._entry(3 * j + a, pooled=False, prefix=prefix, axis=name, rmse=False)
        return undefined

    def pooled(self, m: int) -> dict[str, str]:
        undefined = self._entry(4 * m + 3, pooled=True, prefix="", axis="", rmse=True)
        for a, name in enumerate(AXES):
            prefix = f"per_axis.{name}."
            undefined |= self._entry(4 * m + a, pooled=True, prefix=prefix, axis=name, rmse=True)
        return undefined

    def _entry(self, i: int, *, pooled: bool, prefix: str, axis: str, rmse: bool) -> dict[str, str]:
        found: dict[str, str] = {}
        if not self.r_ok[i]:
            found[prefix + "pearson"] = self._pearson(i, pooled, axis)
        if not self.mse_ok[i]:
            reason = NO_FRAMES if self.frames[i] == 0 else OVERFLOW
            found[prefix + "mse"] = reason
            if rmse:
                found[prefix + "rmse"] = reason
        return found

    def _pearson(self, i: int, pooled: bool, axis: str) -> str:
        along = f" along {axis}" if axis else ""
        if self.frames[i] == 0:
            return NO_FRAMES
        if self.frames[i] == 1:
            what = "sample" if pooled else "frame"
            return f"only 1 {what} counts: a correlation needs at least 2"
        ref_flat, cand_flat = self.ref_flat[i], self.cand_flat[i]
        if ref_flat and cand_flat:
            if pooled:
                return f"no marker moves{along} in either recording (zero variance)"
            return f"neither recording's marker moves{along} (zero variance)"
        if ref_flat or cand_flat:
            side = "reference" if ref_flat else "candidate"
            if pooled:
                return f"no {side} marker moves{along} (zero variance)"
            return f"the {side} marker never moves{along} (zero variance)"
        return OVERFLOW
