"""The result's indicator sections, from the measures' table of every level.

Every number goes through ``significant`` once, as one array: the result keeps
12 significant digits, and the vectorised rounding costs microseconds where a
float-by-float one would cost a millisecond at 50 markers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from services.analysis.measures import WaveformIndicators
from services.c3d.recording import Recording
from services.results.model import AXES, Reason
from services.results.rounding import significant

# Rows of WaveformIndicators.table, in Level's order.
_PEARSON, _MSE, _RMSE, _MAE, _PCT, _CMC, _A1, _A0, _R2 = range(9)
_AXIS_RMSE = frozenset(f"per_axis.{name}.rmse" for name in AXES)
_CODES = {reason: reason.value for reason in Reason}


def indicator_sections(found: WaveformIndicators) -> dict[str, Any]:
    """``indicators``, ``per_axis``, ``per_marker``, ``undefined`` and ``mirror``, JSON-ready.

    Each object's keys in its model's order (``services.results.document``).
    """
    m = len(found.per_marker)
    width = 4 * m + 4
    flat = significant(found.table)
    rows = [flat[k * width : (k + 1) * width] for k in range(9)]

    def level(i: int) -> dict[str, Any]:
        return {
            "pearson": rows[_PEARSON][i],
            "mse": rows[_MSE][i],
            "rmse": rows[_RMSE][i],
            "mae": rows[_MAE][i],
            "rmse_pct_rom": rows[_PCT][i],
            "cmc": rows[_CMC][i],
            "linear_fit": {"a1": rows[_A1][i], "a0": rows[_A0][i], "r2": rows[_R2][i]},
        }

    # One marker's per-axis values are three consecutive entries of each row: sliced once
    # per row here, then picked by marker (50 markers: this loop is the assembly's cost).
    pearson, mse, rmse, mae, pct, cmc, a1, a0, r2 = rows
    per_axis_rows = [
        [row[c : c + 3] for c in range(0, 3 * m, 3)]
        for row in (pearson, mse, mae, pct, cmc, a1, a0, r2)
    ]
    per_marker = []
    for j, (marker, ax_r, ax_mse, ax_mae, ax_pct, ax_cmc, ax_a1, ax_a0, ax_r2) in enumerate(
        zip(found.per_marker, *per_axis_rows, strict=True)
    ):
        i = 3 * m + j
        # A marker's per-axis RMSE is sqrt(mse), not stored: nor is its reason. Codes
        # as text: pydantic validates an enum's value several times faster than the member.
        undefined = marker.undefined
        per_marker.append(
            {
                # In MarkerResult's field order: the document is written as it is.
                "label": marker.label,
                "frames": marker.samples,
                "pearson": pearson[i],
                "mse": mse[i],
                "rmse": rmse[i],
                "mae": mae[i],
                "rmse_pct_rom": pct[i],
                "cmc": cmc[i],
                "linear_fit": {"a1": a1[i], "a0": a0[i], "r2": r2[i]},
                "per_axis": {
                    "pearson": ax_r,
                    "mse": ax_mse,
                    "mae": ax_mae,
                    "rmse_pct_rom": ax_pct,
                    "cmc": ax_cmc,
                    "linear_fit": {"a1": ax_a1, "a0": ax_a0, "r2": ax_r2},
                },
                "undefined": {
                    path: _CODES[reason]
                    for path, reason in undefined.items()
                    if path not in _AXIS_RMSE
                }
                if undefined
                else {},
            }
        )
    pooled = level(4 * m + 3)
    pooled["cmc_undefined_channels"] = found.cmc_undefined_channels
    mirror = found.mirror
    reflected = significant(np.array([mirror.pearson, *mirror.reflected], dtype=float))
    return {
        "indicators": pooled,
        "per_axis": {name: level(4 * m + a) for a, name in enumerate(AXES)},
        "per_marker": per_marker,
        # The pooled level's own paths lose their prefix: "cmc", "per_axis.x.cmc", "mirror...".
        "undefined": {
            path.removeprefix("pooled."): _CODES[reason] for path, reason in found.undefined.items()
        },
        "mirror": {
            "pearson": reflected[0],
            "reflected": dict(zip(AXES, reflected[1:], strict=True)),
            "best_axis": mirror.best_axis,
            "suspected": mirror.suspected,
        },
    }


def set_aside_section(recording: Recording) -> dict[str, list[str]]:
    """The labels set aside while reading, grouped by why (angle, force, unlabelled...)."""
    grouped: dict[str, list[str]] = {}
    for point in recording.set_aside:
        grouped.setdefault(point.reason, []).append(point.label)
    return grouped
