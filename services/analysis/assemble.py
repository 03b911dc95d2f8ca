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
from services.results.model import AXES
from services.results.rounding import significant

# Rows of WaveformIndicators.table, in Level's order.
_PEARSON, _MSE, _RMSE, _MAE, _PCT, _CMC, _A1, _A0, _R2 = range(9)


def indicator_sections(found: WaveformIndicators) -> dict[str, Any]:
    """``indicators``, ``per_axis``, ``per_marker``, ``undefined`` and ``mirror``, JSON-ready."""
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

    per_marker = []
    for j, marker in enumerate(found.per_marker):
        entry = level(3 * m + j)
        c = slice(3 * j, 3 * j + 3)
        entry["label"] = marker.label
        entry["frames"] = marker.samples
        entry["per_axis"] = {
            "pearson": rows[_PEARSON][c],
            "mse": rows[_MSE][c],
            "mae": rows[_MAE][c],
            "rmse_pct_rom": rows[_PCT][c],
            "cmc": rows[_CMC][c],
            "linear_fit": {"a1": rows[_A1][c], "a0": rows[_A0][c], "r2": rows[_R2][c]},
        }
        # A marker's per-axis RMSE is sqrt(mse), not stored: nor is its reason. Codes
        # as text: pydantic validates an enum's value several times faster than the member.
        entry["undefined"] = {
            path: reason.value
            for path, reason in marker.undefined.items()
            if not (path.startswith("per_axis.") and path.endswith(".rmse"))
        }
        per_marker.append(entry)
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
            path.removeprefix("pooled."): reason.value for path, reason in found.undefined.items()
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
