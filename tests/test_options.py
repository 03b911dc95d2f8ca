"""Comparison options: defaults are the paper, schema 1 still reads, bad values are named."""

from __future__ import annotations

from typing import Any

import pytest

from services.errors import InvalidOptions
from services.options import ComparisonOptionsV2, parse_options, validate_options


def test_no_options_are_the_paper_frame_by_frame_comparison() -> None:
    options = parse_options(None)
    assert options == ComparisonOptionsV2()
    assert (options.time.mode, options.cycles.mode, options.space.mode) == ("none",) * 3
    assert options.preprocess.fill_gaps is None and options.preprocess.lowpass is None
    assert validate_options({})["schema_version"] == 2
    # ... of the markers: model points are set aside, nothing is paired by guess.
    assert options.markers.model_points == "set_aside"
    assert options.markers.auto_map is False and options.rowing is None


@pytest.mark.parametrize("raw", [{"schema_version": 1}, {"method": "frame_by_frame"}])
def test_schema_1_is_stored_as_sent_and_runs_as_the_exact_paper(raw: dict[str, Any]) -> None:
    assert validate_options(raw) == {"schema_version": 1, "method": "frame_by_frame"}
    # The paper compared frames index by index whatever the rates: no resampling.
    assert parse_options(raw).preprocess.resample is False
    # ... and every point that is a position, model output included.
    assert parse_options(raw).markers.model_points == "keep"


@pytest.mark.parametrize(
    ("raw", "field"),
    [
        ({"space": {"mode": "affine"}}, "space.mode"),
        ({"time": {"mode": "lag", "max_lag_s": 0}}, "time.max_lag_s"),
        ({"preprocess": {"lowpass": {"cutoff_hz": -6}}}, "preprocess.lowpass.cutoff_hz"),
        ({"preprocess": {"fill_gaps": {"max_frames": 0}}}, "preprocess.fill_gaps.max_frames"),
        ({"preprocess": {"fill_gaps": {"method": "akima"}}}, "preprocess.fill_gaps.method"),
        ({"cycles": {"points": 3}}, "cycles.points"),
        ({"cycles": {"mode": "auto"}, "time": {"mode": "dtw"}}, "cycles"),
        ({"cycles": {"min_period_s": 2, "max_period_s": 1}}, "cycles"),
        ({"markers": {"weights": {"LASI": -1}}}, "markers.weights.LASI"),
        ({"markers": {"map": {"A": "X", "B": "X"}}}, "markers.map"),
        ({"markers": {"subset": []}}, "markers.subset"),
        ({"window": {"candidate": {"start_s": 2, "end_s": 1}}}, "window.candidate"),
        ({"space": {"mode": "rigid", "scale": True}}, "space.scale"),
        ({"schema_version": 3}, "schema_version"),
        ({"markers": {"model_points": "drop"}}, "markers.model_points"),
        ({"markers": {"auto_map": "maybe"}}, "markers.auto_map"),
        ({"rowing": {"handle": ""}}, "rowing.handle"),
        ({"rowing": {"oar": "OAR"}}, "rowing.oar"),
        ({"rowing": {}, "cycles": {"mode": "marker"}}, "rowing"),
        ({"rowing": {}, "time": {"mode": "dtw"}}, "rowing"),
        ({"spm": {}}, "spm"),
        ({"spm": {"alpha": 0.05}, "cycles": {"mode": "whole"}}, "spm"),
        ({"spm": {}, "cycles": {"mode": "none"}}, "spm"),
        ({"spm": {"alpha": 0}, "cycles": {"mode": "auto"}}, "spm.alpha"),
        ({"spm": {"alpha": 0.6}, "cycles": {"mode": "auto"}}, "spm.alpha"),
        ({"spm": {"alpha": True}, "cycles": {"mode": "auto"}}, "spm.alpha"),
        ({"spm": {"alpha": "0.05"}, "cycles": {"mode": "auto"}}, "spm.alpha"),
        ({"spm": {"test": "anova1"}, "cycles": {"mode": "auto"}}, "spm.test"),
        ({"spm": {"tails": 1}, "cycles": {"mode": "auto"}}, "spm.tails"),
        ({"spm": {}, "cycles": {"mode": "bogus"}}, "cycles.mode"),
        ({"difference": "yes"}, "difference"),
        ({"difference": 1}, "difference"),
    ],
)
def test_a_bad_value_is_refused_naming_it(raw: dict[str, Any], field: str) -> None:
    with pytest.raises(InvalidOptions) as caught:
        validate_options(raw)
    assert [e.field for e in caught.value.errors] == [field]


def test_validated_options_round_trip_unchanged() -> None:
    raw = {
        "cycles": {"mode": "marker", "marker": "RHEE", "axis": "z", "pairing": "index"},
        "space": {"mode": "rigid"},
        "markers": {"map": {"RHEE": "R_HEEL"}, "weights": {"RHEE": 2.0}},
        "preprocess": {"fill_gaps": {"max_frames": 5, "method": "cubic"}},
    }
    stored = validate_options(raw)
    assert validate_options(stored) == stored
    assert parse_options(stored).cycles.marker == "RHEE"


def test_rowing_takes_the_cycles_points_and_pairing_and_its_handle() -> None:
    raw = {
        "rowing": {"handle": "HANDLE"},
        "cycles": {"points": 51, "pairing": "index"},
        "markers": {"auto_map": True, "model_points": "keep"},
    }
    stored = validate_options(raw)
    assert stored["rowing"] == {"handle": "HANDLE"}
    assert validate_options(stored) == stored
    options = parse_options(stored)
    assert options.rowing is not None and options.rowing.handle == "HANDLE"
    assert (options.cycles.mode, options.cycles.points, options.cycles.pairing) == (
        "none",
        51,
        "index",
    )
    found = parse_options({"rowing": {}}).rowing
    assert found == parse_options({"rowing": {"handle": None}}).rowing


def test_spm_takes_cycles_or_rowing_and_difference_is_a_flag() -> None:
    assert parse_options({}).spm is None and parse_options({}).difference is False
    for raw in (
        {"spm": {}, "cycles": {"mode": "auto"}},
        {"spm": {"test": "ttest2"}, "cycles": {"mode": "events"}},
        {"spm": {"alpha": 0.5}, "cycles": {"mode": "marker", "marker": "HANDLE"}},
        {"spm": {"alpha": 0.01}, "rowing": {}},
    ):
        stored = validate_options(raw)
        assert validate_options(stored) == stored
    spm = parse_options({"spm": {}, "cycles": {"mode": "auto"}}).spm
    assert spm is not None and (spm.alpha, spm.test) == (0.05, "hotellings2")
    assert parse_options({"spm": None}).spm is None
    assert parse_options({"difference": True}).difference is True
