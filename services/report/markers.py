"""Per-marker results: which markers a report draws, and the CSV export of all of them."""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final

from services.c3d.labels import match_keys
from services.report.errors import UnknownMarkers
from services.results.model import MarkerResult

DEFAULT_COUNT: Final = 3
AXES: Final = ("x", "y", "z")
# The per-marker CSV: the marker's own indicators, then the same per axis.
_MEASURES: Final = ("pearson", "mse", "rmse", "mae", "rmse_pct_rom", "cmc")
# A marker's per-axis entries hold no RMSE of their own (it is the root of their MSE).
_AXIS_MEASURES: Final = ("pearson", "mse", "mae", "rmse_pct_rom", "cmc")
_FIT: Final = ("a1", "a0", "r2")
CSV_COLUMNS: Final = (
    "label",
    *_MEASURES,
    *_FIT,
    "frames",
    *(f"{axis}_{name}" for axis in AXES for name in (*_AXIS_MEASURES, *_FIT)),
)
# A spreadsheet runs a cell that starts so as a formula; labels come from files.
_FORMULA_START: Final = ("=", "+", "-", "@", "\t", "\r")


@dataclass(frozen=True, slots=True)
class MarkerChoice:
    labels: tuple[str, ...]  # as the result names them, in the order to draw
    by_default: bool  # True: the least similar ones, not the caller's


def least_similar(per_marker: Sequence[MarkerResult], count: int = DEFAULT_COUNT) -> list[str]:
    """The ``count`` markers of lowest r, ties broken by the larger RMSE.

    Markers whose r is undefined (one never moved) come after every defined r:
    undefined is not the same as dissimilar.
    """

    def key(entry: MarkerResult) -> tuple[int, float, float]:
        r, rmse = entry.pearson, entry.rmse
        return (
            0 if r is not None else 1,
            r if r is not None else 0.0,
            -rmse if rmse is not None else 0.0,
        )

    return [entry.label for entry in sorted(per_marker, key=key)[:count]]


def choose_markers(per_marker: Sequence[MarkerResult], requested: str | None) -> MarkerChoice:
    """The markers named in ``requested`` (comma-separated), or the least similar three.

    A name matches a compared marker's label as stored or by its match key
    (``lasi`` for ``LASI``, ``LASI`` for ``Anna:LASI``). Raises
    ``UnknownMarkers`` naming every name that matches none.
    """
    labels = [entry.label for entry in per_marker]
    names = [part.strip() for part in (requested or "").split(",") if part.strip()]
    if not names:
        return MarkerChoice(tuple(least_similar(per_marker)), by_default=True)
    by_key = dict(zip(match_keys(labels), labels, strict=True))
    chosen: list[str] = []
    unknown: list[str] = []
    for name in names:
        label = name if name in labels else by_key.get(match_keys([name])[0])
        if label is None:
            unknown.append(name)
        elif label not in chosen:
            chosen.append(label)
    if unknown:
        raise UnknownMarkers(unknown, labels)
    return MarkerChoice(tuple(chosen), by_default=False)


def markers_csv(per_marker: Sequence[MarkerResult]) -> str:
    """One row per compared marker, columns ``CSV_COLUMNS``; empty cells where undefined.

    Numbers are written as their shortest round-trip text, so each cell reads
    back to the result's own double. A label that a spreadsheet would take
    for a formula is written with a leading ``'``.
    """
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\r\n")
    writer.writerow(CSV_COLUMNS)
    for entry in per_marker:
        row: list[str] = [_safe_label(entry.label)]
        row += [_number(getattr(entry, name)) for name in _MEASURES]
        row += [_number(getattr(entry.linear_fit, name)) for name in _FIT]
        row.append(str(entry.frames))
        axes = entry.per_axis
        for a in range(len(AXES)):
            row += [_number(getattr(axes, name)[a]) for name in _AXIS_MEASURES]
            row += [_number(getattr(axes.linear_fit, name)[a]) for name in _FIT]
        writer.writerow(row)
    return out.getvalue()


def _number(value: Any) -> str:
    return repr(float(value)) if _finite(value) else ""


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _safe_label(label: str) -> str:
    return "'" + label if label.startswith(_FORMULA_START) else label
