"""Reading any stored result into the current model: schema 2 as it is, schema 1 upgraded.

Schema 1 is what ``paper-1`` and ``c3dsim-2`` stored: per-marker ``per_axis`` as
``{x: {...}, y: ..., z: ...}``, ``set_aside`` as a list of ``{label, reason}``,
undefined values explained in prose, and each recording's mean cycle inside
``cycles.mean_cycle``. The API serves such a result as it was stored (its own
``schema_version``); the report and the CLI read it through ``read_result``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from services.results.model import AXES, ComparisonResult, Reason

if TYPE_CHECKING:  # numpy is for the report's curves, not for the typed client
    from services.results.curves import Curves

# The schema-1 prose, by the words that tell its reason apart (first match wins).
_PROSE: tuple[tuple[tuple[str, ...], Reason], ...] = (
    (("no frame", "no sample", "no counted sample"), Reason.NO_SAMPLES),
    (("only 1",), Reason.ONE_SAMPLE),
    (("complex",), Reason.COMPLEX),
    (("within a cycle",), Reason.NO_CYCLE_VARIANCE),
    (("range of motion",), Reason.NO_RANGE),
    (("undefined on every", "undefined for every"), Reason.NONE_DEFINED),
    (("neither", "in either"), Reason.BOTH_STILL),
    (("reference marker",), Reason.REFERENCE_STILL),
    (("candidate marker",), Reason.CANDIDATE_STILL),
    (("move", "zero variance"), Reason.BOTH_STILL),
)


class IndicatorsV1(BaseModel):
    """Schema 1's indicators: the paper's three always, the fuller ones (c3dsim-2) beside them."""

    model_config = ConfigDict(extra="allow", frozen=True)

    pearson: float | None = Field(description="pooled r, dimensionless")
    mse: float | None = Field(description="mean squared error, mm²")
    rmse: float | None = Field(description="root mean squared error, mm")


class ComparisonResultV1(BaseModel):
    """Schema 1 as it was stored and is still served (for OpenAPI: the older shape).

    Only the fields every schema-1 result has are described; the rest (the
    fuller indicators, ``options``, ``alignment``, ``cycles`` with its
    ``mean_cycle``) are kept as they were. ``read_result`` reads it into the
    schema-2 model.
    """

    model_config = ConfigDict(extra="allow", frozen=True)

    schema_version: Literal[1]
    algorithm_version: str = Field(default="paper-1", description="paper-1 or c3dsim-2")
    indicators: IndicatorsV1
    frames_compared: int
    markers_compared: int
    coverage: float
    per_axis: dict[str, IndicatorsV1] = Field(description="{x: {...}, y: {...}, z: {...}}")
    per_marker: list[dict[str, Any]] = Field(
        description="each with per_axis {x: {...}, y, z} and undefined reasons in prose"
    )
    unmatched: dict[str, list[str]]
    set_aside: dict[str, list[dict[str, str]]] = Field(description="[{label, reason}]")
    warnings: list[str]
    anticorrelated: bool


def reason_of(prose: str) -> Reason:
    """The code of a schema-1 reason sentence (``overflow`` for any other)."""
    if prose in Reason._value2member_map_:
        return Reason(prose)
    text = prose.lower()
    for words, reason in _PROSE:
        if any(word in text for word in words):
            return reason
    return Reason.OVERFLOW


def read_result(data: dict[str, Any]) -> ComparisonResult:
    """A stored result of any schema as the current model (``ValidationError`` if malformed)."""
    if data.get("schema_version") == 2:
        return ComparisonResult.model_validate(data)
    return ComparisonResult.model_validate(_upgrade(data))


def legacy_curves(data: dict[str, Any]) -> Curves | None:
    """The mean cycles a schema-1 result carried inside it, as curves; None if none."""
    import numpy as np

    from services.results.curves import Curves

    mean = ((data.get("cycles") or {}).get("mean_cycle")) or {}
    reference, candidate = mean.get("reference") or {}, mean.get("candidate") or {}
    labels = tuple(label for label in reference if label in candidate)
    if not labels:
        return None

    def stack(side: dict[str, Any]) -> Any:
        columns = [np.array(side[label], dtype=np.float64) for label in labels]
        return np.stack(columns, axis=1).astype(np.float32)  # None -> NaN

    return Curves(labels, stack(reference), stack(candidate))


def _reasons(found: dict[str, str] | None, *, top: bool = False) -> dict[str, Reason]:
    return {
        (path.removeprefix("pooled.") if top else path): reason_of(prose)
        for path, prose in (found or {}).items()
    }


def _marker(entry: dict[str, Any]) -> dict[str, Any]:
    axes = entry.get("per_axis") or {}

    def column(key: str) -> list[Any]:
        return [(axes.get(name) or {}).get(key) for name in AXES]

    def fit_column(key: str) -> list[Any]:
        return [((axes.get(name) or {}).get("linear_fit") or {}).get(key) for name in AXES]

    return {
        **{k: v for k, v in entry.items() if k not in ("per_axis", "undefined")},
        "per_axis": {
            "pearson": column("pearson"),
            "mse": column("mse"),
            "mae": column("mae"),
            "rmse_pct_rom": column("rmse_pct_rom"),
            "cmc": column("cmc"),
            "linear_fit": {"a1": fit_column("a1"), "a0": fit_column("a0"), "r2": fit_column("r2")},
        },
        "undefined": _reasons(entry.get("undefined")),
    }


def _upgrade(data: dict[str, Any]) -> dict[str, Any]:
    per_marker = [_marker(entry) for entry in data.get("per_marker") or []]
    set_aside: dict[str, dict[str, list[str]]] = {}
    for role in ("reference", "candidate"):
        grouped: dict[str, list[str]] = {}
        for point in (data.get("set_aside") or {}).get(role) or []:
            grouped.setdefault(point["reason"], []).append(point["label"])
        set_aside[role] = grouped
    empty: dict[str, Any] = {"reference": [], "candidate": []}
    found = {
        "indicators": {},
        "per_axis": {name: {} for name in AXES},
        "unmatched": empty,
        "reference": {},
        "candidate": {},
        "anticorrelated": False,
        "coverage": 0.0,
        "frames_compared": 0,
        "markers_compared": len(per_marker),
        **data,
        "schema_version": 2,
        "algorithm_version": data.get("algorithm_version") or "paper-1",
        "samples_compared": sum(int(m.get("frames") or 0) for m in per_marker),
        "per_marker": per_marker,
        "undefined": _reasons(data.get("undefined"), top=True),
        "mirror": data.get("mirror") or {"reflected": dict.fromkeys(AXES)},
        "set_aside": set_aside,
        "options": data.get("options") or {},
        "curves": None,
    }
    cycles = data.get("cycles")
    if cycles:
        found["cycles"] = {
            **cycles,
            "per_cycle": [
                {**entry, "undefined": _reasons(entry.get("undefined"))}
                for entry in cycles.get("per_cycle") or []
            ],
        }
        found["curves"] = {"mean_cycle": bool(cycles.get("mean_cycle")), "dtw_path": False}
    return found
