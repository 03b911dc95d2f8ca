"""A fuller set of waveform indicators for aligned reference and candidate trajectories.

Input: ``reference`` (X) and ``candidate`` (Y), float64 arrays of shape
``(G, F, M, 3)``: G cycles (1 when whole recordings are compared), F frames,
M paired markers in the same column order, axes x, y, z; millimetres; NaN =
missing. A sample (g, f, m) counts only where its three coordinates are finite
in both. A *channel* is one marker m and axis a; n_m is the number of counted
samples of marker m over all cycles (the same for its 3 axes). Every channel
sum below runs over the counted samples of all G cycles stacked.

Channel sums (x = X[g, f, m, a], y = Y[g, f, m, a], m_x, m_y the channel means):
E = Σ (x - y)², A = Σ |x - y|, C_xy = Σ (x - m_x)(y - m_y), C_xx = Σ (x - m_x)²,
C_yy = Σ (y - m_y)². Levels: a channel; a marker (its 3 axes); an axis (every
marker, that axis); pooled (every channel). Per-marker weights w_m >= 0 (None:
all 1) multiply a marker's terms at the axis and pooled levels only; scaling
all weights by one factor changes nothing, and w_m = 0 is the same as leaving
marker m out. Σ_w below is Σ over the level's channels of w_m times the term.

1. **pearson** (dimensionless), **mse** (mm²), **rmse** (mm), the paper's:
   r = Σ_w C_xy / sqrt(Σ_w C_xx · Σ_w C_yy); MSE = Σ_w E / Σ_w n_m over the
   level's channels (so 3 Σ w_m n_m values pooled); RMSE = sqrt(MSE). With
   weights None these are ``services.indicators.compare``'s numbers on the
   same samples, from the same kernel's sums. r is
   insensitive to an offset per channel and to one common positive scale;
   MSE and RMSE to nothing but marker order.
2. **mae** (mm) = Σ_w A / Σ_w n_m: the mean absolute coordinate difference.
   Like the MSE it moves with every offset or scale, but a few large errors
   weigh on it less than on the RMSE.
3. **rmse_pct_rom** (%): per channel 100 · RMSE / ROM with ROM = max - min of
   the reference over the channel's counted samples; at a marker, axis or
   pooled level 100 · RMSE / mean ROM, the mean over that level's channels
   that have counted samples, weighted by w_m at the axis and pooled levels.
   Insensitive to a common offset of both recordings and to a common scale of
   both (a ratio of two lengths); undefined when the mean ROM is 0.
4. **cmc** (dimensionless), Ferrari, Cutti and Cappello (Gait & Posture 31
   (2010) 540-542), the between-protocol form, per channel with P = 2
   protocols (p = 1 the reference, p = 2 the candidate):
   CMC = sqrt(1 - [Σ_g Σ_p Σ_f (Y_gpf - Ȳ_gf)² / Σ_g F_g (P - 1)]
                / [Σ_g Σ_p Σ_f (Y_gpf - Ȳ_g)² / Σ_g (P F_g - 1)]),
   Ȳ_gf the mean over p at (g, f), Ȳ_g the mean over p and f of cycle g. With
   gaps, F_g is the number of frames of cycle g counted in both, so the
   degrees of freedom G F (P - 1) and G (P F - 1) of the paper become
   Σ_g F_g and Σ_g (2 F_g - 1) over the cycles with F_g > 0. With P = 2 the
   numerator is E / (2 Σ_g F_g). When the bracketed ratio exceeds 1 (the
   variance between the two recordings exceeds the total, e.g. opposite or
   uncorrelated curves) the CMC is not a real number: it is None with the
   reason, never clipped to 0, so that it cannot be read as a poor but real
   similarity. Per marker: the mean of its defined axis CMCs; per axis and
   pooled: the w_m-weighted mean of the defined channel CMCs, and the pooled
   level counts the channels (of markers with w_m > 0) whose CMC is undefined.
   Symmetric in the two recordings and insensitive to the order of the
   cycles, but to no offset, gain or shape difference: it falls with all
   three at once and, unlike r, depends on the range of motion.
5. **linear_fit** (Iosa et al., BioMed Research International 2014, the linear
   fit method): per channel the least-squares line of the candidate against
   the reference (reference on the abscissa), y = a1 x + a0:
   a1 = C_xy / C_xx (dimensionless: the amplitude ratio), a0 = m_y - a1 m_x
   (mm, as it is: the offset), r2 = C_xy² / (C_xx C_yy) (the R² of the fit,
   the square of the channel's r: the similarity of shape). r2 is insensitive
   to offset and to any non-zero scale (a mirror too); a1 to offset; a0 to
   nothing. Per marker: the mean over its defined axes of each of a1, a0, r2;
   per axis and pooled: the w_m-weighted mean over the defined channels.
   Undefined when the reference channel never moves (C_xx = 0); r2 also when
   the candidate channel never moves (C_yy = 0).
6. **mirror**: the pooled r with the candidate's axis k negated, for k in
   x, y, z. Negating y_k flips only the sign of that axis' C_xy (the channel
   means are removed, so where the mirror plane lies does not matter), so
   r_k = (Σ_w C_xy - 2 Σ_w C_xy[axis k]) / sqrt(Σ_w C_xx · Σ_w C_yy).
   ``best_axis`` is the axis of the largest r_k if it beats r, else None;
   ``suspected`` when that r_k exceeds r by more than ``MIRROR_MARGIN`` (0.2)
   and is above ``MIRROR_FLOOR`` (0.5).

Sources: the CMC is Ferrari et al.'s between-protocol formula as it is
quoted in c3dsim's specification, and the linear fit follows the abstract of
Iosa et al. (a1, a0 and R² read as amplitude, offset and shape); neither
paper's full text was at hand to check the details against. Some studies
report a complex CMC as 0; this module reports None with the reason instead.
Gaps, weights and the per-marker and pooled means are this module's own
extensions, stated above.

Every sum comes from the one compiled kernel (``services.indicators.kernel``,
two passes in frame order): ``stack_sums`` runs it on ``(G, F, M, 3)`` stacks,
and a caller holding whole recordings runs ``marker_sums`` through their paired
columns and hands the sums to ``indicators_from_sums``. With weights None the
paper's r, MSE and RMSE here are ``compare``'s to the last bit of its sums.

An indicator the data leave undefined is None, and an ``undefined`` mapping
beside it gives the reason as a ``Reason`` code, keyed by its path in that
entry (``"cmc"``, ``"per_axis.y.cmc"``, ``"linear_fit.a1"``; top-level paths
start with ``pooled.``, ``per_axis.`` or ``mirror.``); ``to_dict`` spells each
out (``describe``). No float is ever NaN or infinite.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

from services.indicators.breakdown import pearson
from services.indicators.kernel import MarkerSums, marker_sums
from services.results.model import Reason

AXES = ("x", "y", "z")
MIRROR_MARGIN = 0.2  # a reflected r must beat the plain r by more than this...
MIRROR_FLOOR = 0.5  # ...and be above this, for a mirror to be suspected

NO_SAMPLES = "no sample where the marker is present in both recordings"
NO_WEIGHTED_SAMPLES = "no counted sample on a marker with weight > 0"
ONE_SAMPLE = "only 1 sample counts: a correlation needs at least 2"
COMPLEX = "complex (the between-protocol variance exceeds the total variance)"
OVERFLOW = "too large for float64 (the coordinates overflow the sums)"

_KEYS = (
    "pearson",
    "mse",
    "rmse",
    "mae",
    "rmse_pct_rom",
    "cmc",
    "linear_fit.a1",
    "linear_fit.a0",
    "linear_fit.r2",
)
_MEANS = frozenset(_KEYS[5:])  # the indicators averaged over channels, not pooled from sums
_DEFINED: Mapping[str, Reason] = MappingProxyType({})
_AXIS_PREFIXES = tuple(f"per_axis.{name}." for name in AXES)


class Level(NamedTuple):
    """Every indicator of one level (channel, marker, axis or pooled); None where undefined."""

    pearson: float | None
    mse_mm2: float | None
    rmse_mm: float | None
    mae_mm: float | None
    rmse_pct_rom: float | None  # %
    cmc: float | None
    a1: float | None  # dimensionless
    a0_mm: float | None
    r2: float | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "pearson": self.pearson,
            "mse": self.mse_mm2,
            "rmse": self.rmse_mm,
            "mae": self.mae_mm,
            "rmse_pct_rom": self.rmse_pct_rom,
            "cmc": self.cmc,
            "linear_fit": {"a1": self.a1, "a0": self.a0_mm, "r2": self.r2},
        }


class _Levels:
    """The table's columns as ``Level``s, made on first use: the result's assembly reads
    the table itself (``services.analysis.assemble``), so most comparisons never need them."""

    __slots__ = ("_built", "_table", "markers")

    def __init__(self, table: np.ndarray, markers: int) -> None:
        self._table = table
        self._built: list[Level] | None = None
        self.markers = markers

    def __getitem__(self, column: int) -> Level:
        if self._built is None:
            self._built = _levels_of(self._table)
        return self._built[column]


def _levels_of(table: np.ndarray) -> list[Level]:
    # Each level's row of Python numbers, None where undefined: one conversion and one
    # search for the undefined entries for the whole table, not one per indicator.
    by_level: list[list[float | None]] = table.T.tolist()
    bad = ~np.isfinite(table)
    if bad.any():
        levels_bad, keys_bad = np.nonzero(bad.T)
        for i, k in zip(levels_bad.tolist(), keys_bad.tolist(), strict=True):
            by_level[i][k] = None
    return [Level(*row) for row in by_level]


# NamedTuples, not dataclasses, for the per-marker entries: one per marker, on the hot path.
class MarkerWaveform(NamedTuple):
    """One marker: its indicators over its 3 axes, and per axis."""

    label: str
    samples: int  # counted samples (g, f) of this marker
    undefined: Mapping[str, Reason]  # "cmc", "per_axis.y.cmc"... -> reason
    column: int  # j, the marker's column in the input
    levels: _Levels  # the table's, shared by every marker of one result

    @property
    def indicators(self) -> Level:
        return self.levels[3 * self.levels.markers + self.column]

    @property
    def per_axis(self) -> tuple[Level, Level, Level]:  # x, y, z
        j = 3 * self.column
        return (self.levels[j], self.levels[j + 1], self.levels[j + 2])

    def to_dict(self) -> dict[str, Any]:
        entry: dict[str, Any] = {"label": self.label, **self.indicators.to_dict()}
        entry["samples"] = self.samples
        entry["per_axis"] = {
            name: level.to_dict() for name, level in zip(AXES, self.per_axis, strict=True)
        }
        if self.undefined:
            entry["undefined"] = {
                path: describe(reason, path, pooled=False)
                for path, reason in self.undefined.items()
            }
        return entry


class MirrorCheck(NamedTuple):
    """The pooled r with the candidate's x, y or z negated, against the plain pooled r."""

    pearson: float | None
    reflected: tuple[float | None, float | None, float | None]  # x, y, z negated
    best_axis: str | None  # the axis whose reflection beats r most; None if none does
    suspected: bool

    def to_dict(self) -> dict[str, Any]:
        return {
            "pearson": self.pearson,
            "reflected": dict(zip(AXES, self.reflected, strict=True)),
            "best_axis": self.best_axis,
            "suspected": self.suspected,
        }


@dataclass(frozen=True, slots=True, eq=False)
class WaveformIndicators:
    """The indicators of the module docstring at every level; ``to_dict`` is the JSON form."""

    per_marker: tuple[MarkerWaveform, ...]  # input column order
    mirror: MirrorCheck
    samples: int  # counted (g, f, m) samples
    cmc_undefined_channels: int  # channels of markers with w_m > 0 whose CMC is None
    undefined: Mapping[str, Reason]  # "pooled.cmc", "per_axis.y.cmc", "mirror.pearson"...
    # (9, 4M + 4): the indicators of ``Level`` (rows, in its order) at every level
    # (columns, laid out as below), NaN where undefined: for vectorised rounding.
    table: np.ndarray
    levels: _Levels  # the table's columns as Levels

    @property
    def pooled(self) -> Level:
        return self.levels[4 * self.levels.markers + 3]

    @property
    def per_axis(self) -> tuple[Level, Level, Level]:  # x, y, z, over every marker
        p = 4 * self.levels.markers
        return (self.levels[p], self.levels[p + 1], self.levels[p + 2])

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; ``json.dumps(..., allow_nan=False)`` accepts it."""
        pooled = self.pooled.to_dict()
        pooled["cmc_undefined_channels"] = self.cmc_undefined_channels
        result: dict[str, Any] = {
            "pooled": pooled,
            "per_axis": {
                name: level.to_dict() for name, level in zip(AXES, self.per_axis, strict=True)
            },
            "per_marker": [marker.to_dict() for marker in self.per_marker],
            "mirror": self.mirror.to_dict(),
            "samples": self.samples,
        }
        if self.undefined:
            result["undefined"] = {
                path: describe(reason, path, pooled=True) for path, reason in self.undefined.items()
            }
        return result


# --- the sums --------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class _Channels:
    """Per-channel sums and statistics, each ``(M, 3)`` unless said otherwise (mm, mm²)."""

    counts: np.ndarray  # (M,) int64: n_m
    sq_diff: np.ndarray  # E
    abs_diff: np.ndarray  # A
    cross: np.ndarray  # C_xy
    ref_sq: np.ndarray  # C_xx
    cand_sq: np.ndarray  # C_yy
    ref_mean: np.ndarray  # m_x (NaN where n_m = 0)
    cand_mean: np.ndarray  # m_y
    rom: np.ndarray  # reference max - min (NaN where n_m = 0)
    cmc_between: np.ndarray  # the CMC's numerator variance (NaN where n_m = 0)
    cmc_total: np.ndarray  # the CMC's denominator variance (NaN where no degree of freedom)


def stack_sums(x_mm: np.ndarray, y_mm: np.ndarray) -> MarkerSums:
    """The kernel's sums of ``(G, F, M, 3)`` stacks paired column by column, cycle by cycle."""
    g, f, m, _ = x_mm.shape
    columns = np.arange(m, dtype=np.uintp)
    flat_x = np.ascontiguousarray(x_mm, dtype=np.float64).reshape(g * f, m, 3)
    flat_y = np.ascontiguousarray(y_mm, dtype=np.float64).reshape(g * f, m, 3)
    return marker_sums(flat_x, flat_y, columns, columns, g * f, max(g, 1) if f else 1)


def _channels(s: MarkerSums) -> _Channels:
    counts = s.counts
    seen = (counts > 0)[:, None]
    frames = s.cycle_counts[:, :, None].astype(np.float64)  # (G, M, 1): F_g
    ref_g, cand_g = s.cycle_sums_mm2[3], s.cycle_sums_mm2[4]
    gap = s.cycle_means_mm[..., :3] - s.cycle_means_mm[..., 3:]
    n = np.maximum(counts, 1)[:, None].astype(np.float64)
    with np.errstate(all="ignore"):
        # Σ_p Σ_f (Y_gpf - Ȳ_g)² = C_xx,g + C_yy,g + F_g (m_x,g - m_y,g)² / 2: the
        # within-cycle centred sums plus the gap between the two cycle means.
        total_ss = (ref_g + cand_g + frames * gap * gap / 2.0).sum(axis=0)
        dof = np.clip(2 * s.cycle_counts - 1, 0, None).sum(axis=0)[:, None]
        cmc_total = np.where(dof > 0, np.maximum(total_ss, 0.0) / np.maximum(dof, 1), np.nan)
        cmc_between = np.where(seen, s.sums_mm2[0] / (2.0 * n), np.nan)
    return _Channels(
        counts=counts,
        sq_diff=s.sums_mm2[0],
        abs_diff=s.abs_diff_mm,
        cross=s.sums_mm2[1],
        ref_sq=s.sums_mm2[2],
        cand_sq=s.sums_mm2[3],
        ref_mean=np.where(seen, s.means_mm[:, :3], np.nan),
        cand_mean=np.where(seen, s.means_mm[:, 3:], np.nan),
        rom=np.where(seen, s.rom_mm, np.nan),
        cmc_between=cmc_between,
        cmc_total=cmc_total,
    )


# --- every level at once ---------------------------------------------------------------------
#
# Flat vectors over every level, m markers: [0, 3m) channel (j, a) at 3j + a; [3m, 4m) marker j;
# [4m, 4m + 3) axis a; 4m + 3 pooled.


def _summed(channels: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(K, M, 3) channel sums at every level, (K, 4M + 4): each itself, over axes, weighted
    over markers, pooled.

    K channels in one call (a handful of numpy calls instead of a handful per channel):
    each sum runs over the same elements in the same order as on its own (M, 3) array.
    """
    k = channels.shape[0]
    weighted = weights[None, :, None] * channels
    return np.concatenate(
        (
            channels.reshape(k, -1),
            channels.sum(axis=2),
            weighted.sum(axis=1),
            weighted.sum(axis=(1, 2))[:, None],
        ),
        axis=1,
    )


def _averaged(channels: np.ndarray, weights: np.ndarray, include: np.ndarray) -> np.ndarray:
    """(K, M, 3) channel values at every level, (K, 4M + 4): mean over the marker's included
    axes, and the w-weighted mean over the included channels of an axis or of all; NaN where
    none is. K at once, as ``_summed``."""
    k = channels.shape[0]
    value = np.where(include, channels, 0.0)
    weight = weights[None, :, None] * include
    weighted = weight * value
    with np.errstate(all="ignore"):
        return np.concatenate(
            (
                np.where(include, channels, np.nan).reshape(k, -1),
                value.sum(axis=2) / include.sum(axis=2),
                weighted.sum(axis=1) / weight.sum(axis=1),
                (weighted.sum(axis=(1, 2)) / weight.sum(axis=(1, 2)))[:, None],
            ),
            axis=1,
        )


def _check(
    reference: np.ndarray, candidate: np.ndarray, weights: np.ndarray | None, markers: int | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = np.asarray(reference, dtype=np.float64)
    y = np.asarray(candidate, dtype=np.float64)
    if x.shape != y.shape or x.ndim < 2 or x.shape[-1] != 3:
        raise ValueError(
            f"reference {x.shape} and candidate {y.shape} must share one shape (..., markers, 3)"
        )
    if markers is not None and x.shape[-2] != markers:
        raise ValueError(f"{x.shape[-2]} marker columns but {markers} labels")
    m = x.shape[-2]
    if weights is None:
        return x, y, np.ones(m)
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (m,) or not np.isfinite(w).all() or (w < 0).any():
        raise ValueError(f"weights must be {m} finite numbers >= 0, not shape {w.shape}")
    return x, y, w


def waveform_indicators(
    reference: np.ndarray,
    candidate: np.ndarray,
    labels: Sequence[str],
    weights: np.ndarray | None = None,
) -> WaveformIndicators:
    """Every indicator of the module docstring, at every level.

    ``reference``, ``candidate``: ``(G, F, M, 3)`` mm, NaN = missing, paired by
    column; ``labels``: M marker labels; ``weights``: ``(M,)`` w_m >= 0 or None
    (all 1). ``ValueError`` on shapes that disagree or invalid weights.
    """
    x, y, w = _check(reference, candidate, weights, len(labels))
    if x.ndim != 4:
        raise ValueError(f"reference and candidate must be (G, F, M, 3), not {x.shape}")
    return indicators_from_sums(stack_sums(x, y), labels, None if weights is None else w)


def indicators_from_sums(
    sums: MarkerSums, labels: Sequence[str], weights: np.ndarray | None = None
) -> WaveformIndicators:
    """``waveform_indicators`` from the kernel's sums (``marker_sums`` or ``stack_sums``).

    The frame-by-frame comparison calls the kernel on the recordings themselves
    (through their paired columns, no copy) and the aligned one on its stacks:
    both end here, in the same formulas.
    """
    m = len(labels)
    if sums.counts.shape != (m,):
        raise ValueError(f"{sums.counts.shape[0]} summed markers but {m} labels")
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64)
    c = _channels(sums)
    counts3 = np.repeat(c.counts[:, None], 3, axis=1)
    values, e, cross, ref_sq, cand_sq, abs_diff = _summed(
        np.stack((counts3.astype(np.float64), c.sq_diff, c.cross, c.ref_sq, c.cand_sq, c.abs_diff)),
        w,
    )
    seen = counts3 > 0
    (rom,) = _averaged(c.rom[None], w, seen[None])
    with np.errstate(all="ignore"):
        mse = np.where(values > 0, e / np.maximum(values, 1e-300), np.nan)
        rmse = np.sqrt(mse)
        mae = np.where(values > 0, abs_diff / np.maximum(values, 1e-300), np.nan)
        pct = np.where(rom > 0, 100.0 * rmse / rom, np.nan)
        ratio = c.cmc_between / c.cmc_total
        cmc_ch = np.where(ratio <= 1.0, np.sqrt(1.0 - ratio), np.nan)
        moves = c.ref_sq > 0
        a1_ch = np.where(moves, c.cross / c.ref_sq, np.nan)
        a0_ch = c.cand_mean - a1_ch * c.ref_mean
    r = pearson(cross, ref_sq, cand_sq)
    r_ch = r[: 3 * m].reshape(m, 3)
    r2_ch = r_ch * r_ch
    means = np.stack((cmc_ch, a1_ch, a0_ch, r2_ch))
    # (len(_KEYS), 4m + 4): the indicators of Level, in its order, at every level.
    table = np.concatenate(
        (np.stack((r, mse, rmse, mae, pct)), _averaged(means, w, np.isfinite(means)))
    )
    bad = ~np.isfinite(table)
    broken = bad.any(axis=0)
    levels = _Levels(table, m)
    marker_broken = (broken[: 3 * m].reshape(m, 3).any(axis=1) | broken[3 * m : 4 * m]).tolist()
    # Built only when something is undefined: a comparison of moving markers has no reason
    # to explain, and a reason is looked up per undefined entry, not per indicator.
    explain = (
        _Explainer.of(
            values=values,
            ref_sq=ref_sq,
            cand_sq=cand_sq,
            rom=rom,
            counts=c.counts,
            cmc_total=c.cmc_total.ravel(),
            bad=bad,
            m=m,
        )
        if broken.any()
        else None
    )
    samples_of = c.counts.tolist()
    per_marker = tuple(
        MarkerWaveform(
            label=str(label),
            samples=samples_of[j],
            undefined=explain.marker(j) if explain is not None and marker_broken[j] else _DEFINED,
            column=j,
            levels=levels,
        )
        for j, label in enumerate(labels)
    )
    pooled_r = float(table[0, 4 * m + 3])
    mirror = _mirror(c, w, pooled_r if math.isfinite(pooled_r) else None)
    undefined = explain.pooled() if explain is not None and broken[4 * m :].any() else {}
    if mirror.pearson is None and "pooled.pearson" in undefined:
        reason = undefined["pooled.pearson"]
        undefined["mirror.pearson"] = reason
        undefined |= {f"mirror.reflected.{name}": reason for name in AXES}
    return WaveformIndicators(
        per_marker=per_marker,
        mirror=mirror,
        samples=int(c.counts.sum()),
        cmc_undefined_channels=int(((w > 0)[:, None] & ~np.isfinite(cmc_ch)).sum()),
        undefined=MappingProxyType(undefined) if undefined else _DEFINED,
        table=table,
        levels=levels,
    )


def _mirror(c: _Channels, w: np.ndarray, plain: float | None) -> MirrorCheck:
    cross_axis = (w[:, None] * c.cross).sum(axis=0)  # (3,)
    total = cross_axis.sum()
    ref_sq = np.full(3, (w[:, None] * c.ref_sq).sum())
    cand_sq = np.full(3, (w[:, None] * c.cand_sq).sum())
    # y_k -> -y_k flips the sign of axis k's centred cross sum and of nothing else.
    reflected_all = pearson(total - 2.0 * cross_axis, ref_sq, cand_sq)
    reflected = _none_where(reflected_all, np.isfinite(reflected_all))
    if plain is None or not np.isfinite(reflected_all).all():
        return MirrorCheck(plain, (reflected[0], reflected[1], reflected[2]), None, False)
    best = int(np.argmax(reflected_all))
    best_r = float(reflected_all[best])
    beats = best_r > plain
    return MirrorCheck(
        pearson=plain,
        reflected=(reflected[0], reflected[1], reflected[2]),
        best_axis=AXES[best] if beats else None,
        suspected=bool(best_r - plain > MIRROR_MARGIN and best_r > MIRROR_FLOOR),
    )


class CyclePooled(NamedTuple):
    """One cycle's pooled pearson, mse (mm²), rmse (mm), mae (mm) and counted samples."""

    pearson: float | None
    mse: float | None
    rmse: float | None
    mae: float | None
    samples: int
    undefined: Mapping[str, Reason]


def per_cycle_pooled(sums: MarkerSums, weights: np.ndarray | None = None) -> list[CyclePooled]:
    """Each cycle's pooled indicators from the kernel's per-cycle sums (``stack_sums``).

    Same definitions and weights as ``waveform_indicators``, each cycle's channel
    means its own: r_g = Σ_w C_xy,g / sqrt(Σ_w C_xx,g Σ_w C_yy,g), MSE_g = Σ_w E_g /
    Σ_w 3 F_g,m, MAE_g = Σ_w A_g / Σ_w 3 F_g,m.
    """
    m = sums.counts.shape[0]
    w = np.ones(m) if weights is None else np.asarray(weights, dtype=np.float64)
    e, a, cross, ref_sq, cand_sq = (np.einsum("gma,m->g", part, w) for part in sums.cycle_sums_mm2)
    values = 3.0 * (sums.cycle_counts @ w)
    with np.errstate(all="ignore"):
        mse = np.where(values > 0, e / np.maximum(values, 1e-300), np.nan)
        mae = np.where(values > 0, a / np.maximum(values, 1e-300), np.nan)
        rmse = np.sqrt(mse)
    r = pearson(cross, ref_sq, cand_sq)
    samples = sums.cycle_counts.sum(axis=1).tolist()
    found = []
    for g, row in enumerate(
        zip(r.tolist(), mse.tolist(), rmse.tolist(), mae.tolist(), strict=True)
    ):
        numbers = [v if math.isfinite(v) else None for v in row]
        undefined: dict[str, Reason] = {}
        if values[g] == 0:
            undefined = dict.fromkeys(("pearson", "mse", "rmse", "mae"), Reason.NO_SAMPLES)
        else:
            for key, value in zip(("mse", "rmse", "mae"), numbers[1:], strict=True):
                if value is None:
                    undefined[key] = Reason.OVERFLOW
            if numbers[0] is None:
                undefined["pearson"] = _still(ref_sq[g] == 0.0, cand_sq[g] == 0.0)
        r_g, mse_g, rmse_g, mae_g = numbers
        found.append(CyclePooled(r_g, mse_g, rmse_g, mae_g, int(samples[g]), undefined or _DEFINED))
    return found


def pooled_only(
    reference: np.ndarray, candidate: np.ndarray, weights: np.ndarray | None = None
) -> dict[str, Any]:
    """Just the pooled pearson, mse (mm²), rmse (mm), mae (mm) and the counted samples.

    ``reference``, ``candidate``: ``(..., M, 3)`` mm, NaN = missing, e.g. one
    cycle ``(F, M, 3)``; every leading axis is pooled. Same definitions and
    weights as ``waveform_indicators``; an ``undefined`` map when one is None.
    """
    x, y, w = _check(reference, candidate, weights, None)
    one = per_cycle_pooled(
        stack_sums(x.reshape(1, -1, *x.shape[-2:]), y.reshape(1, -1, *y.shape[-2:])), w
    )[0]
    found: dict[str, Any] = {
        "pearson": one.pearson,
        "mse": one.mse,
        "rmse": one.rmse,
        "mae": one.mae,
        "samples": one.samples,
    }
    if one.undefined:
        found["undefined"] = {
            key: describe(reason, f"pooled.{key}", pooled=True)
            for key, reason in one.undefined.items()
        }
    return found


# --- why an indicator is undefined (off the common path) -------------------------------------


def _none_where(values: np.ndarray, ok: np.ndarray) -> list[float | None]:
    found: list[float | None] = values.tolist()
    if not ok.all():
        for i in np.flatnonzero(~ok).tolist():
            found[i] = None
    return found


def _still(ref_flat: bool, cand_flat: bool) -> Reason:
    if ref_flat and cand_flat:
        return Reason.BOTH_STILL
    if ref_flat:
        return Reason.REFERENCE_STILL
    return Reason.CANDIDATE_STILL if cand_flat else Reason.OVERFLOW


@dataclass(frozen=True, slots=True, eq=False)
class _Explainer:
    """The reason for each undefined entry of the flat vectors (see the layout above).

    The per-level figures are Python lists and the undefined keys are listed per
    column once (``of``): a reason is asked for each undefined entry only, and
    indexing a list costs a fraction of indexing an array element by element.
    """

    values: list[float]  # (weighted) values summed per level
    ref_sq: list[float]  # Σ_w C_xx per level
    cand_sq: list[float]
    rom: list[float]  # mean ROM per level
    counts: list[int]  # (M,) n_m
    cmc_total: list[float]  # (3M,) the CMC's total variance per channel
    undefined_keys: dict[int, list[str]]  # column -> the keys of _KEYS undefined there, in order
    m: int

    @classmethod
    def of(
        cls,
        *,
        values: np.ndarray,
        ref_sq: np.ndarray,
        cand_sq: np.ndarray,
        rom: np.ndarray,
        counts: np.ndarray,
        cmc_total: np.ndarray,
        bad: np.ndarray,
        m: int,
    ) -> _Explainer:
        """From the flat vectors and ``bad``, ``(len(_KEYS), 4m + 4)``: True where undefined."""
        columns, rows = np.nonzero(bad.T)  # column-major: each column's keys in _KEYS order
        undefined_keys: dict[int, list[str]] = {}
        for column, row in zip(columns.tolist(), rows.tolist(), strict=True):
            undefined_keys.setdefault(column, []).append(_KEYS[row])
        return cls(
            values=values.tolist(),
            ref_sq=ref_sq.tolist(),
            cand_sq=cand_sq.tolist(),
            rom=rom.tolist(),
            counts=counts.tolist(),
            cmc_total=cmc_total.tolist(),
            undefined_keys=undefined_keys,
            m=m,
        )

    def marker(self, j: int) -> dict[str, Reason]:
        # Called for each marker with an undefined entry (every marker of two uncorrelated
        # recordings: their CMC is complex): plain loops, no closure or dict merge per level.
        found: dict[str, Reason] = {}
        for key in self.undefined_keys.get(3 * self.m + j, ()):
            found[key] = self._marker_reason(j, key)
        for a, prefix in enumerate(_AXIS_PREFIXES):
            for key in self.undefined_keys.get(3 * j + a, ()):
                found[prefix + key] = self._channel_reason(j, a, key)
        return found

    def pooled(self) -> dict[str, Reason]:
        p = 4 * self.m
        found = {"pooled." + key: self._level_reason(p + 3, key) for key in self._keys(p + 3)}
        for a, prefix in enumerate(_AXIS_PREFIXES):
            for key in self._keys(p + a):
                found[prefix + key] = self._level_reason(p + a, key)
        return found

    def _keys(self, i: int) -> list[str]:
        return self.undefined_keys.get(i, [])

    def _channel_reason(self, j: int, a: int, key: str) -> Reason:
        if self.counts[j] == 0:
            return Reason.NO_SAMPLES
        i = 3 * j + a
        ref_flat, cand_flat = self.ref_sq[i] == 0.0, self.cand_sq[i] == 0.0
        if key == "pearson":
            return Reason.ONE_SAMPLE if self.counts[j] == 1 else _still(ref_flat, cand_flat)
        if key == "rmse_pct_rom" and self.rom[i] == 0.0:
            return Reason.NO_RANGE
        if key == "cmc":
            if not self.cmc_total[i] > 0.0:
                return Reason.NO_CYCLE_VARIANCE
            return Reason.COMPLEX
        if key in ("linear_fit.a1", "linear_fit.a0") or (key == "linear_fit.r2" and ref_flat):
            return Reason.REFERENCE_STILL
        if key == "linear_fit.r2" and cand_flat:
            return Reason.CANDIDATE_STILL
        return Reason.OVERFLOW

    def _marker_reason(self, j: int, key: str) -> Reason:
        if self.counts[j] == 0:
            return Reason.NO_SAMPLES
        if key in _MEANS:
            return Reason.NONE_DEFINED
        i = 3 * self.m + j
        if key == "pearson":
            if self.counts[j] == 1:
                return Reason.ONE_SAMPLE
            return _still(self.ref_sq[i] == 0.0, self.cand_sq[i] == 0.0)
        if key == "rmse_pct_rom" and self.rom[i] == 0.0:
            return Reason.NO_RANGE
        return Reason.OVERFLOW

    def _level_reason(self, i: int, key: str) -> Reason:
        if self.values[i] == 0:
            return Reason.NO_SAMPLES
        if key in _MEANS:
            return Reason.NONE_DEFINED
        if key == "pearson":
            return _still(self.ref_sq[i] == 0.0, self.cand_sq[i] == 0.0)
        if key == "rmse_pct_rom" and self.rom[i] == 0.0:
            return Reason.NO_RANGE
        return Reason.OVERFLOW


# --- the prose of each reason, where it sits ---------------------------------------------------


def describe(reason: Reason, path: str, *, pooled: bool) -> str:
    """The sentence for ``reason`` at ``path`` of a marker entry (``pooled`` False) or of the
    top level (True): the README's prose for the codes, in the words of that place."""
    parts = path.split(".")
    along = f" along {parts[1]}" if parts[0] == "per_axis" else ""
    key = parts[-1] if parts[-2:-1] != ["linear_fit"] else f"linear_fit.{parts[-1]}"
    if parts[0] == "mirror":
        key = "pearson"
    if pooled:
        return _level_prose(reason, key, along)
    return _channel_prose(reason, key, along) if along else _marker_prose(reason, key)


def _level_prose(reason: Reason, key: str, along: str) -> str:
    match reason:
        case Reason.NO_SAMPLES:
            return NO_WEIGHTED_SAMPLES
        case Reason.NONE_DEFINED:
            return f"undefined for every marker with weight > 0{along}"
        case Reason.BOTH_STILL:
            return f"no marker with weight > 0 moves{along} in either recording (zero variance)"
        case Reason.REFERENCE_STILL | Reason.CANDIDATE_STILL:
            side = "reference" if reason is Reason.REFERENCE_STILL else "candidate"
            return f"no {side} marker with weight > 0 moves{along} (zero variance)"
        case Reason.NO_RANGE:
            return f"no reference marker with weight > 0 moves{along} (range of motion 0)"
    return _common_prose(reason)


def _channel_prose(reason: Reason, key: str, along: str) -> str:
    fit = key.startswith("linear_fit.")
    match reason:
        case Reason.NO_RANGE:
            return f"the reference marker does not move{along} (range of motion 0)"
        case Reason.NO_CYCLE_VARIANCE:
            return f"neither recording varies within a cycle{along} (zero total variance)"
        case Reason.REFERENCE_STILL if fit:
            return f"the reference marker never moves{along} (zero variance): no fit"
        case Reason.CANDIDATE_STILL if fit:
            return f"the candidate marker never moves{along} (zero variance): R² is 0/0"
    return _marker_prose(reason, key, along)


def _marker_prose(reason: Reason, key: str, along: str = "") -> str:
    match reason:
        case Reason.NONE_DEFINED:
            return "undefined on every axis of the marker (see per_axis)"
        case Reason.BOTH_STILL:
            return f"neither recording's marker moves{along} (zero variance)"
        case Reason.REFERENCE_STILL | Reason.CANDIDATE_STILL:
            side = "reference" if reason is Reason.REFERENCE_STILL else "candidate"
            return f"the {side} marker never moves{along} (zero variance)"
        case Reason.NO_RANGE:
            return "the reference marker does not move (range of motion 0 on every axis)"
    return _common_prose(reason)


def _common_prose(reason: Reason) -> str:
    return {
        Reason.NO_SAMPLES: NO_SAMPLES,
        Reason.ONE_SAMPLE: ONE_SAMPLE,
        Reason.COMPLEX: COMPLEX,
        Reason.OVERFLOW: OVERFLOW,
        Reason.NO_CYCLE_VARIANCE: "neither recording varies within a cycle (zero total variance)",
    }.get(reason, str(reason))
