"""Where in the cycle two recordings differ: Statistical Parametric Mapping (spm1d) per marker.

For each marker, the reference's cycles are one group and the candidate's the
other, each cycle time-normalised to the same points (``cycles.normalise_cycles``):
arrays ``(cycles, points, 3)`` in mm, 0 % at the first point and 100 % at the
last. The test is spm1d's (Pataky's ``spm1d`` 0.4.55, called, not re-implemented):

* ``hotellings2`` (default): the two-sample Hotelling's T² test of the 3D
  position as one variable, ``spm1d.stats.hotellings2(reference, candidate)``,
  inference at ``alpha`` by random field theory (RFT). T² is symmetric in the
  two groups and never negative.
* ``ttest2``: per axis, ``spm1d.stats.ttest2(candidate, reference)`` (spm1d's
  default, unequal variances), two-tailed inference at ``alpha``. The order
  makes t positive where the candidate's mean lies above the reference's on
  that axis; a cluster's ``sign`` says which way it goes. ``max_statistic`` is
  the largest |t|.

What spm1d returns is reported as it is: ``threshold`` is the critical value
``zstar`` (RFT, with spm1d's Bonferroni check; found by a faster root search on
spm1d's own RFT function, see ``threshold``), ``max_statistic`` the largest
value of the statistic curve, and each supra-threshold cluster gives its
interpolated endpoints (spm1d's, in nodes ``0..points-1``) as % of the cycle,
``100 * node / (points - 1)``, with its cluster-level p value. The cycle is
not treated as circular (spm1d's default): a difference spanning 100 % and 0 %
shows as two clusters.

**No correction across markers or axes.** Each marker (with ``ttest2``, each
axis of each marker) is tested at ``alpha`` on its own, so with 50 markers
about 50 * alpha of them can show a cluster by chance when nothing differs.
The RFT threshold corrects only for the many instants within one curve.

Which cycles count: a cycle is used for a marker only when that marker is
present at every point of it; the others are left out of that marker's test
and counted (``*_cycles_left_out``). An axis on which a marker does not move
(within ``STILL_MM`` across every cycle of both recordings, e.g. the lateral
axis of a planar model) carries no information and is left out of that
marker's test (``axes`` lists those tested); if it stands still at different
places in the two recordings the test is degenerate.

Never raises for data it cannot test: the marker's entry carries a ``reason``
instead of numbers. ``too_few_cycles``: fewer than 2 cycles in a group, or for
Hotelling's T² fewer than ``axes + 2`` in both together (the pooled covariance
needs ``n_ref + n_cand - 2 >= axes``; spm1d divides by zero on 2 vs 2 in 3D).
``too_few_axes``: Hotelling's T² needs at least 2 moving axes. ``no_variation``:
the marker does not move at all. ``degenerate``: spm1d rejected the data or
returned a non-finite figure (identical cycles in a group: zero variance).

spm1d imports matplotlib at import (about 1.3 s of CPU on top of scipy), so it
is imported on first use, not when this module is, and ``warm_up`` lets a
worker pay that once at start instead of in its first comparison.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from types import ModuleType
from typing import Any, Final, Literal

import numpy as np

SpmTest = Literal["hotellings2", "ttest2"]
SpmReason = Literal["too_few_cycles", "too_few_axes", "no_variation", "degenerate"]

AXES: Final = ("x", "y", "z")
MIN_CYCLES: Final = 2
# An axis varying less than this (mm) over every cycle of both recordings stands
# still: far below marker noise (~0.1 mm), above float rounding of lab coordinates.
STILL_MM: Final = 1e-6


@cache
def _spm1d() -> ModuleType:
    # Imported here, once per process: spm1d pulls in matplotlib.pyplot, which the
    # API process (it imports the pipeline) should not pay for at start.
    import spm1d

    module: ModuleType = spm1d
    return module


def warm_up() -> float:
    """Import spm1d and run one small test; returns the seconds it took.

    Call once at worker start (as for the indicators kernel): the import is
    about 1.3 s of CPU, most of it matplotlib, which spm1d imports
    unconditionally. Errors propagate: a worker without a working spm1d should
    not start.
    """
    started = time.perf_counter()
    rng = np.random.default_rng(0)
    reference = np.cumsum(rng.normal(size=(4, 11, 3)), axis=1)
    candidate = np.cumsum(rng.normal(size=(4, 11, 3)), axis=1)
    _hotellings2(reference, candidate, 0.05)
    return time.perf_counter() - started


@dataclass(frozen=True, slots=True)
class SpmCluster:
    """A stretch of the cycle where the statistic exceeds the threshold.

    ``start_pct``/``end_pct``: spm1d's interpolated endpoints in % of the cycle;
    ``p``: the cluster-level p value (RFT); ``sign``: with ``ttest2``, +1 where the
    candidate lies above the reference on that axis, -1 below; None with T².
    """

    start_pct: float
    end_pct: float
    p: float
    sign: int | None = None

    def to_dict(self) -> dict[str, Any]:
        found: dict[str, Any] = {"start_pct": self.start_pct, "end_pct": self.end_pct, "p": self.p}
        if self.sign is not None:
            found["sign"] = self.sign
        return found


@dataclass(frozen=True, slots=True)
class SpmInference:
    """One test's figures, or why there are none (``reason`` and ``detail``, numbers None)."""

    threshold: float | None
    max_statistic: float | None
    clusters: tuple[SpmCluster, ...]
    reason: SpmReason | None = None
    detail: str | None = None

    def to_dict(self) -> dict[str, Any]:
        if self.reason is not None:
            return {"reason": self.reason, "detail": self.detail}
        return {
            "threshold": self.threshold,
            "max_statistic": self.max_statistic,
            "clusters": [c.to_dict() for c in self.clusters],
        }


def _without(reason: SpmReason, detail: str) -> SpmInference:
    return SpmInference(None, None, (), reason, detail)


@dataclass(frozen=True, slots=True)
class MarkerSpm:
    """One marker's test.

    With ``hotellings2`` the figures are in ``inference``; with ``ttest2`` in
    ``per_axis`` (keys x, y, z) and ``inference`` is None. A marker-level
    ``reason`` (too few cycles, no movement) replaces both.
    """

    label: str
    reference_cycles: int
    candidate_cycles: int
    reference_cycles_left_out: int
    candidate_cycles_left_out: int
    axes: tuple[str, ...]
    inference: SpmInference | None
    per_axis: dict[str, SpmInference] | None
    reason: SpmReason | None = None
    detail: str | None = None

    def to_dict(self) -> dict[str, Any]:
        found: dict[str, Any] = {
            "label": self.label,
            "cycles": {
                "reference": self.reference_cycles,
                "candidate": self.candidate_cycles,
                "reference_left_out": self.reference_cycles_left_out,
                "candidate_left_out": self.candidate_cycles_left_out,
            },
            "axes": list(self.axes),
        }
        if self.reason is not None:
            found.update(reason=self.reason, detail=self.detail)
        elif self.per_axis is not None:
            found["per_axis"] = {axis: entry.to_dict() for axis, entry in self.per_axis.items()}
        elif self.inference is not None:
            found.update(self.inference.to_dict())
        return found


@dataclass(frozen=True, slots=True, eq=False)
class SpmResult:
    """Every marker's test, and the statistic curves kept apart (they are bulky).

    ``curves``: ``(markers, points)`` T² with ``hotellings2``, ``(markers, points,
    3)`` t with ``ttest2``; NaN where a marker (or axis) has no test.
    """

    alpha: float
    test: SpmTest
    points: int
    markers: tuple[MarkerSpm, ...]
    curves: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the curves are left out)."""
        return {
            "alpha": self.alpha,
            "test": self.test,
            "points": self.points,
            "corrected_across_markers": False,
            "markers": [m.to_dict() for m in self.markers],
        }


def _check(reference: np.ndarray, candidate: np.ndarray, labels: Sequence[str]) -> None:
    for name, stack in (("reference", reference), ("candidate", candidate)):
        if stack.ndim != 4 or stack.shape[3] != 3:
            raise ValueError(
                f"{name} must have shape (cycles, points, markers, 3), not {stack.shape}"
            )
    if reference.shape[1:] != candidate.shape[1:]:
        raise ValueError(
            f"reference {reference.shape} and candidate {candidate.shape} must share "
            "points and markers"
        )
    if reference.shape[1] < 2:
        raise ValueError(f"need at least 2 points per cycle, got {reference.shape[1]}")
    if len(labels) != reference.shape[2]:
        raise ValueError(f"{len(labels)} labels for {reference.shape[2]} markers")


def spm_compare(
    reference: np.ndarray,
    candidate: np.ndarray,
    labels: Sequence[str],
    *,
    alpha: float = 0.05,
    test: SpmTest = "hotellings2",
) -> SpmResult:
    """SPM of every marker: the reference's cycles against the candidate's.

    ``reference``: ``(reference cycles, points, markers, 3)`` and ``candidate``
    ``(candidate cycles, points, markers, 3)``, time-normalised, mm, NaN where
    missing, markers paired in the same order as ``labels``. See the module
    docstring for the tests, the cycles used and the reasons.
    """
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"alpha must be within (0, 1), got {alpha}")
    if test not in ("hotellings2", "ttest2"):
        raise ValueError(f"test must be 'hotellings2' or 'ttest2', got {test!r}")
    ref = np.asarray(reference, dtype=np.float64)
    cand = np.asarray(candidate, dtype=np.float64)
    _check(ref, cand, labels)
    points, markers = ref.shape[1], ref.shape[2]
    shape = (markers, points) if test == "hotellings2" else (markers, points, 3)
    curves = np.full(shape, np.nan)
    entries = [
        _marker(ref[:, :, m], cand[:, :, m], str(label), alpha, test, curves[m])
        for m, label in enumerate(labels)
    ]
    return SpmResult(alpha=alpha, test=test, points=points, markers=tuple(entries), curves=curves)


def _whole_cycles(stack: np.ndarray) -> np.ndarray:
    """The cycles of ``(cycles, points, 3)`` in which the marker is present throughout."""
    kept: np.ndarray = stack[np.isfinite(stack).all(axis=(1, 2))]
    return kept


def _marker(
    ref_all: np.ndarray,
    cand_all: np.ndarray,
    label: str,
    alpha: float,
    test: SpmTest,
    curve: np.ndarray,
) -> MarkerSpm:
    ref, cand = _whole_cycles(ref_all), _whole_cycles(cand_all)
    counts = (len(ref), len(cand), len(ref_all) - len(ref), len(cand_all) - len(cand))

    def entry(
        axes: tuple[str, ...],
        inference: SpmInference | None = None,
        per_axis: dict[str, SpmInference] | None = None,
        reason: SpmReason | None = None,
        detail: str | None = None,
    ) -> MarkerSpm:
        return MarkerSpm(label, *counts, axes, inference, per_axis, reason, detail)

    if len(ref) < MIN_CYCLES or len(cand) < MIN_CYCLES:
        return entry(
            (),
            reason="too_few_cycles",
            detail=f"{len(ref)} reference and {len(cand)} candidate cycles with the marker "
            f"present throughout; the test needs at least {MIN_CYCLES} in each",
        )
    moving, problem = _moving_axes(ref, cand)
    if problem is not None:
        return entry((), reason="degenerate", detail=problem)
    if not moving:
        return entry((), reason="no_variation", detail="the marker does not move in any cycle")
    names = tuple(AXES[a] for a in moving)
    if test == "ttest2":
        per_axis: dict[str, SpmInference] = {}
        for a, name in enumerate(AXES):
            if a not in moving:
                per_axis[name] = _without("no_variation", f"the marker does not move along {name}")
                continue
            found, z = _ttest2(ref[:, :, a], cand[:, :, a], alpha)
            per_axis[name] = found
            if z is not None:
                curve[:, a] = z
        return entry(names, per_axis=per_axis)
    if len(moving) < 2:
        return entry(
            names,
            reason="too_few_axes",
            detail=f"the marker moves along {names[0]} only; Hotelling's T2 needs 2 axes "
            "(test 'ttest2' tests each axis)",
        )
    needed = len(moving) + 2
    if len(ref) + len(cand) < needed:
        return entry(
            names,
            reason="too_few_cycles",
            detail=f"{len(ref)} + {len(cand)} cycles; Hotelling's T2 on {len(moving)} axes "
            f"needs at least {needed} together",
        )
    found, z = _hotellings2(ref[:, :, moving], cand[:, :, moving], alpha)
    if z is None:
        return entry(names, reason=found.reason, detail=found.detail)
    curve[:] = z
    return entry(names, inference=found)


def _moving_axes(ref: np.ndarray, cand: np.ndarray) -> tuple[list[int], str | None]:
    """The axes along which the marker moves, or why a still one makes the test degenerate.

    An axis still in both recordings at one place is left out (it says nothing);
    still in each but at two places, the difference has no variance to test against.
    """
    moving: list[int] = []
    for a, name in enumerate(AXES):
        if float(np.ptp(np.concatenate([ref[:, :, a], cand[:, :, a]]))) > STILL_MM:
            if float(np.ptp(ref[:, :, a])) <= STILL_MM and float(np.ptp(cand[:, :, a])) <= STILL_MM:
                return [], (
                    f"the marker stands still along {name} in both recordings, at different "
                    "places: the difference has no variance to test"
                )
            moving.append(a)
    return moving, None


_SPM1D_FAILURES: Final = (ValueError, ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError)


def _run(call: Any) -> tuple[Any, str | None]:
    """spm1d's inference object, or why it could not be had (its message)."""
    try:
        # spm1d computes undefined intermediate values with warnings on some
        # degenerate inputs; the finiteness check below is what decides.
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            return call(), None
    except _SPM1D_FAILURES as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        return None, f"spm1d: {type(exc).__name__}: {message[:200]}"


def _finite(inference: Any) -> str | None:
    z = np.asarray(inference.z, dtype=np.float64)
    if not (np.isfinite(z).all() and math.isfinite(float(inference.zstar))):
        return "spm1d returned a non-finite statistic or threshold (zero variance?)"
    if any(c.P is None or not math.isfinite(float(c.P)) for c in inference.clusters):
        return "spm1d returned a non-finite cluster p value"
    return None


def _clusters(inference: Any, points: int, *, signed: bool) -> tuple[SpmCluster, ...]:
    scale = 100.0 / (points - 1)
    found = []
    for cluster in inference.clusters:
        start, end = cluster.endpoints
        found.append(
            SpmCluster(
                start_pct=float(start) * scale,
                end_pct=float(end) * scale,
                p=float(cluster.P),
                sign=int(cluster.csign) if signed else None,
            )
        )
    return tuple(found)


def threshold(raw: Any, alpha: float) -> float:
    """The RFT critical value of an spm1d SPM object at (one-tailed) ``alpha``.

    spm1d solves ``P(z) = alpha`` for the corrected p value P of its RFT (with
    the Bonferroni check, ``spm1d.rft1d.prob.rft``) by minimising ``(P(z) -
    alpha)^2`` with Nelder-Mead from an approximate start: about 70 evaluations
    of P, two thirds of a marker's whole test. P falls monotonically with z, so
    a bracketing root search (Brent's method) on the same function finds the
    same root in about 10: the thresholds agree to ~1e-11 relative (spm1d's own
    search stops at xtol 1e-9), which the tests check against spm1d called
    directly. Nothing can be cached instead: the threshold depends on the
    degrees of freedom, the node count and the marker's own smoothness
    estimate, so no two markers share one.
    """
    from scipy import optimize

    prob = _spm1d().rft1d.prob
    df, resels, nodes = raw.df, raw.resels, float(raw.Q)

    def excess(z: float) -> float:
        return float(prob.rft(1, 0, raw.STAT, z, df, resels, 1, nodes)[0]) - alpha

    start = float(prob._approx_threshold(raw.STAT, alpha, df, resels, 1))
    low, high = 0.5 * start, 2.0 * start
    for _ in range(60):  # P is 1 near 0 and falls to 0: a bracket exists
        if excess(low) > 0.0:
            break
        low *= 0.5
    for _ in range(60):
        if excess(high) < 0.0:
            break
        high *= 2.0
    root: float = optimize.brentq(excess, low, high, xtol=1e-12, rtol=4 * np.finfo(float).eps)
    return root


def _inference(raw: Any, alpha: float, *, two_tailed: bool) -> Any:
    """spm1d's ``raw.inference(alpha)``, step by step as spm1d 0.4.55 takes them
    (``spm1d.stats._spm._SPM.inference``: interpolated clusters, not circular,
    Bonferroni check), with the threshold from ``threshold``."""
    zstar = threshold(raw, 0.5 * alpha if two_tailed else alpha)
    clusters = raw._get_clusters(zstar, two_tailed, True, False)
    clusters = raw._cluster_inference(clusters, two_tailed, True)
    p_set = raw._setlevel_inference(zstar, clusters, two_tailed, True)
    return raw._build_spmi(alpha, zstar, clusters, p_set, two_tailed)


def _hotellings2(
    ref: np.ndarray, cand: np.ndarray, alpha: float
) -> tuple[SpmInference, np.ndarray | None]:
    """Hotelling's T2 of the reference against the candidate (one-tailed)."""
    return _tested(lambda spm1d: spm1d.stats.hotellings2(ref, cand), ref, alpha, two_tailed=False)


def _ttest2(
    ref: np.ndarray, cand: np.ndarray, alpha: float
) -> tuple[SpmInference, np.ndarray | None]:
    """t of the candidate against the reference (two-tailed: t > 0, the candidate above)."""
    return _tested(lambda spm1d: spm1d.stats.ttest2(cand, ref), ref, alpha, two_tailed=True)


def _tested(
    statistic: Callable[[Any], Any], ref: np.ndarray, alpha: float, *, two_tailed: bool
) -> tuple[SpmInference, np.ndarray | None]:
    """One spm1d test with inference at ``alpha``: its figures and statistic curve, or why not."""
    spm1d = _spm1d()
    inference, problem = _run(lambda: _inference(statistic(spm1d), alpha, two_tailed=two_tailed))
    if inference is not None:
        problem = _finite(inference)
    if problem is not None:
        return _without("degenerate", problem), None
    z = np.asarray(inference.z, dtype=np.float64)
    found = SpmInference(
        threshold=float(inference.zstar),
        max_statistic=float(np.abs(z).max() if two_tailed else z.max()),
        clusters=_clusters(inference, ref.shape[1], signed=two_tailed),
    )
    return found, z
