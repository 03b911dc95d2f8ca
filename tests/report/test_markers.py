"""Which markers a report draws, and the per-marker CSV (on a real comparison's result)."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import analyse
from services.c3d.recording import Recording
from services.options import parse_options
from services.report.errors import UnknownMarkers
from services.report.markers import CSV_COLUMNS, choose_markers, least_similar, markers_csv
from services.results.model import MarkerResult


def _entry(label: str, pearson: float | None, rmse: float | None, frames: int = 0) -> MarkerResult:
    none3 = [None, None, None]
    fit = {"a1": none3, "a0": none3, "r2": none3}
    axes = {key: none3 for key in ("pearson", "mse", "mae", "rmse_pct_rom", "cmc")}
    return MarkerResult.model_validate(
        {
            "label": label,
            "pearson": pearson,
            "rmse": rmse,
            "frames": frames,
            "per_axis": {**axes, "linear_fit": fit},
        }
    )


def test_least_similar_orders_by_r_then_by_the_larger_rmse() -> None:
    per_marker = [
        _entry("A", 0.99, 1.0),
        _entry("B", 0.50, 2.0),
        _entry("C", 0.50, 9.0),
        _entry("FLAT", None, 0.0),
        _entry("D", 0.70, 3.0),
    ]
    assert least_similar(per_marker) == ["C", "B", "D"]
    # Undefined r comes after every defined one, not first.
    assert least_similar(per_marker, 5) == ["C", "B", "D", "A", "FLAT"]


def test_markers_are_found_by_label_or_match_key_and_unknown_ones_named() -> None:
    per_marker = [_entry("LASI", 0.9, 1.0), _entry("Anna:RASI", 0.8, 2.0)]
    choice = choose_markers(per_marker, " lasi, RASI ,LASI")
    assert choice.labels == ("LASI", "Anna:RASI") and not choice.by_default
    assert choose_markers(per_marker, None).by_default
    assert choose_markers(per_marker, " , ").labels == ("Anna:RASI", "LASI")
    with pytest.raises(UnknownMarkers) as raised:
        choose_markers(per_marker, "LASI,XYZ,<b>")
    assert raised.value.unknown == ("XYZ", "<b>")
    assert "'XYZ'" in raised.value.message and "LASI" in raised.value.message


@pytest.fixture(scope="module")
def result(treadmill: Recording, hostile_treadmill: Recording) -> dict[str, Any]:
    # The candidate: the same walk 5 mm further along x, with a sine of 3 mm RMS added on z.
    moved = hostile_treadmill.positions_mm.copy()
    moved[..., 0] += 5.0
    moved[..., 2] += 3.0 * math.sqrt(2) * np.sin(np.arange(len(moved))[:, None] / 7.0)
    candidate = dataclasses.replace(hostile_treadmill, positions_mm=moved)
    # Model points kept: all 62 points of the file are compared, as counted below.
    keep = {"markers": {"model_points": "keep"}}
    return analyse(hostile_treadmill, candidate, parse_options(keep)).to_dict()


def _cell(value: Any) -> str:
    return "" if value is None else repr(float(value))


def _markers(result: dict[str, Any]) -> list[MarkerResult]:
    return [MarkerResult.model_validate(entry) for entry in result["per_marker"]]


def test_csv_rows_are_the_results_per_marker_numbers(result: dict[str, Any]) -> None:
    rows = list(csv.DictReader(io.StringIO(markers_csv(_markers(result)))))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) == len(result["per_marker"]) == 62
    for row, entry in zip(rows, result["per_marker"], strict=True):
        assert row["label"] == entry["label"]
        assert int(row["frames"]) == entry["frames"] == 1206
        for name in ("pearson", "mse", "rmse", "mae", "rmse_pct_rom", "cmc"):
            assert row[name] == _cell(entry[name]), name
        for name in ("a1", "a0", "r2"):
            assert row[name] == _cell(entry["linear_fit"][name]), name
        values = entry["per_axis"]
        for a, axis in enumerate("xyz"):
            for name in ("pearson", "mse", "mae", "rmse_pct_rom", "cmc"):
                assert row[f"{axis}_{name}"] == _cell(values[name][a]), (axis, name)
            assert row[f"{axis}_r2"] == _cell(values["linear_fit"]["r2"][a])
    # The 5 mm shift along x is all of x's error: every marker's x MSE is 25 mm².
    assert all(float(row["x_mse"]) == pytest.approx(25.0, rel=1e-9) for row in rows)
    assert all(float(row["x_pearson"]) == pytest.approx(1.0, abs=1e-12) for row in rows)
    # A sine of RMS 3 mm over whole periods, nearly: z's MSE is close to 9 mm² for all.
    assert all(float(row["z_mse"]) == pytest.approx(9.0, rel=0.01) for row in rows)


def test_csv_cells_read_back_to_the_same_doubles(result: dict[str, Any]) -> None:
    rows = list(csv.DictReader(io.StringIO(markers_csv(_markers(result)))))
    for row, entry in zip(rows, result["per_marker"], strict=True):
        assert float(row["pearson"]) == entry["pearson"]
        assert float(row["rmse"]) == entry["rmse"]


def test_a_label_a_spreadsheet_would_run_is_quoted() -> None:
    text = markers_csv([_entry("=HYPERLINK(1)", 1.0, None, frames=3)])
    row = next(csv.DictReader(io.StringIO(text)))
    assert row["label"] == "'=HYPERLINK(1)"
    assert row["pearson"] == "1.0" and row["mse"] == "" and row["frames"] == "3"
