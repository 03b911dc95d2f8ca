"""What ``compare`` (the paper's indicators, the library call) found, and its dict form.

Not the service's result: a comparison's result, the one the API serves, is
``services.results.model.ComparisonResult`` (schema 2), built by the pipeline
from the same kernel's sums. ``to_dict`` here keeps the paper's schema-1 shape
(per-axis objects, reasons in prose) for callers of ``compare``.

Units: MSE in mm², RMSE in mm, r dimensionless. An indicator the data leave
undefined is ``None``, and an ``undefined`` mapping beside it gives the reason,
keyed by the indicator's path inside that entry (``"pearson"``,
``"per_axis.z.pearson"``). No float is ever NaN or infinite.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

from services.c3d.recording import SetAsidePoint

AXES = ("x", "y", "z")


class AxisIndicators(NamedTuple):
    """The indicators of one axis, pooled over every marker."""

    pearson: float | None
    mse_mm2: float | None
    rmse_mm: float | None


# NamedTuples, not frozen dataclasses: a comparison builds one per marker, and
# at 50 markers the dataclass constructors alone cost ~5% of the 2 ms budget.
class MarkerIndicators(NamedTuple):
    """One matched marker, over the frames where it is present in both recordings."""

    label: str  # the reference's display label
    frames: int  # frames counted for this marker
    pearson: float | None
    mse_mm2: float | None
    rmse_mm: float | None
    axis_pearson: tuple[float | None, float | None, float | None]  # x, y, z
    axis_mse_mm2: tuple[float | None, float | None, float | None]  # x, y, z
    undefined: Mapping[str, str]  # indicator path -> why it is None; empty if none is

    def to_dict(self) -> dict[str, Any]:
        r, mse = self.axis_pearson, self.axis_mse_mm2
        entry: dict[str, Any] = {
            "label": self.label,
            "pearson": self.pearson,
            "mse": self.mse_mm2,
            "rmse": self.rmse_mm,
            "frames": self.frames,
            "per_axis": {
                "x": {"pearson": r[0], "mse": mse[0]},
                "y": {"pearson": r[1], "mse": mse[1]},
                "z": {"pearson": r[2], "mse": mse[2]},
            },
        }
        if self.undefined:
            entry["undefined"] = dict(self.undefined)
        return entry


@dataclass(frozen=True, slots=True)
class RecordingFacts:
    """What the result says about each input recording."""

    frames: int
    rate_hz: float | None  # None if the file's rate is not a finite number
    markers: int

    def to_dict(self) -> dict[str, Any]:
        return {"frames": self.frames, "rate_hz": self.rate_hz, "markers": self.markers}


@dataclass(frozen=True, slots=True, eq=False)
class ComparisonResult:
    """The paper's indicators for a reference and a candidate, with their breakdowns.

    ``pearson``, ``mse_mm2`` and ``rmse_mm`` are pooled over every counted
    sample, marker and axis; ``coverage`` is counted samples / (n x matched
    markers).
    """

    SCHEMA_VERSION: ClassVar[int] = 1

    pearson: float | None
    mse_mm2: float | None  # None only if the sum overflows float64
    rmse_mm: float | None
    frames_compared: int  # n = min(frames of the reference, frames of the candidate)
    markers_compared: int
    samples_compared: int  # counted (frame, marker) samples
    coverage: float
    per_axis: tuple[AxisIndicators, AxisIndicators, AxisIndicators]  # x, y, z
    per_marker: tuple[MarkerIndicators, ...]  # reference order
    undefined: Mapping[str, str]  # "pearson", "per_axis.z.pearson"... -> reason
    unmatched_reference: tuple[str, ...]  # display labels found only in the reference
    unmatched_candidate: tuple[str, ...]
    set_aside_reference: tuple[SetAsidePoint, ...]
    set_aside_candidate: tuple[SetAsidePoint, ...]
    reference: RecordingFacts
    candidate: RecordingFacts
    warnings: tuple[str, ...]

    @property
    def anticorrelated(self) -> bool:
        """Pooled r < 0, nothing more.

        The paper reads a negative r as a mirror image; walking the opposite way gives it too.
        """
        return self.pearson is not None and self.pearson < 0.0

    def to_dict(self) -> dict[str, Any]:
        """The schema-1 shape; ``json.dumps(..., allow_nan=False)`` accepts it."""
        result: dict[str, Any] = {
            "schema_version": self.SCHEMA_VERSION,
            "indicators": {"pearson": self.pearson, "mse": self.mse_mm2, "rmse": self.rmse_mm},
            "frames_compared": self.frames_compared,
            "markers_compared": self.markers_compared,
            "coverage": self.coverage,
            "per_axis": {
                name: {"pearson": axis.pearson, "mse": axis.mse_mm2, "rmse": axis.rmse_mm}
                for name, axis in zip(AXES, self.per_axis, strict=True)
            },
            "per_marker": [marker.to_dict() for marker in self.per_marker],
            "unmatched": {
                "reference": list(self.unmatched_reference),
                "candidate": list(self.unmatched_candidate),
            },
            "set_aside": {
                "reference": [_point(p) for p in self.set_aside_reference],
                "candidate": [_point(p) for p in self.set_aside_candidate],
            },
            "warnings": list(self.warnings),
            "anticorrelated": self.anticorrelated,
            "reference": self.reference.to_dict(),
            "candidate": self.candidate.to_dict(),
        }
        if self.undefined:
            result["undefined"] = dict(self.undefined)
        return result


def _point(point: SetAsidePoint) -> dict[str, str]:
    return {"label": point.label, "reason": point.reason}
