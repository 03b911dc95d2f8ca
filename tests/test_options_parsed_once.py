"""parse_options parses each distinct options once: equal options share one frozen model."""

from __future__ import annotations

import copy
from typing import Any

import pytest
from pydantic import ValidationError

from services import options as options_module
from services.errors import InvalidOptions
from services.options import ComparisonOptionsV2, parse_options, validate_options

_LAG: dict[str, Any] = {"time": {"mode": "lag", "max_lag_s": 0.5}, "schema_version": 2}


def test_equal_options_give_the_same_object_whatever_their_key_order() -> None:
    first = parse_options(copy.deepcopy(_LAG))
    reordered = {"schema_version": 2, "time": {"max_lag_s": 0.5, "mode": "lag"}}
    assert parse_options(reordered) is first
    assert first == ComparisonOptionsV2.model_validate(_LAG)
    # Stored options (every default filled in) read back as the same object too.
    stored = validate_options(_LAG)
    assert parse_options(stored) is parse_options(copy.deepcopy(stored)) == first
    assert parse_options(None) is parse_options({}) == ComparisonOptionsV2()


def test_different_options_give_different_objects_each_as_validated() -> None:
    other = {"time": {"mode": "lag", "max_lag_s": 0.25}}
    lag, shorter = parse_options(_LAG), parse_options(other)
    assert lag is not shorter
    assert (lag.time.max_lag_s, shorter.time.max_lag_s) == (0.5, 0.25)
    # True, 1 and 1.0 are equal in Python and written apart: a strict flag refuses 1.
    assert parse_options({"difference": True}).difference is True
    with pytest.raises(InvalidOptions) as refused:
        parse_options({"difference": 1})
    assert [error.field for error in refused.value.errors] == ["difference"]


def test_invalid_options_raise_every_time() -> None:
    bad = {"time": {"mode": "lag", "max_lag_s": -1.0}}
    for _ in range(3):
        with pytest.raises(InvalidOptions) as refused:
            parse_options(bad)
        assert [error.field for error in refused.value.errors] == ["time.max_lag_s"]
    # NaN is written null, as None is: an accepted None must not let a NaN through.
    assert parse_options({"time": {"mode": "lag", "max_lag_s": None}}).time.max_lag_s is None
    for _ in range(2):
        with pytest.raises(InvalidOptions) as refused:
            parse_options({"time": {"mode": "lag", "max_lag_s": float("nan")}})
        assert [error.field for error in refused.value.errors] == ["time.max_lag_s"]


def test_options_changed_after_parsing_are_parsed_again() -> None:
    raw: dict[str, Any] = {"space": {"mode": "rigid"}}
    assert parse_options(raw).space.mode == "rigid"
    raw["space"]["mode"] = "affine"
    with pytest.raises(InvalidOptions):
        parse_options(raw)
    # Not JSON (a tuple of labels): parsed as pydantic reads it, every time.
    subset = parse_options({"markers": {"subset": ("LASI", "RASI")}})
    assert subset.markers.subset == ["LASI", "RASI"]
    assert parse_options({"markers": {"subset": ["LASI", "RASI"]}}) == subset


def test_the_shared_model_cannot_be_changed_and_the_memory_is_bounded() -> None:
    shared = parse_options(_LAG)
    with pytest.raises(ValidationError):
        shared.time.mode = "dtw"  # type: ignore[misc]
    for seconds in range(1, 3 * options_module._PARSED_MAX):
        parse_options({"time": {"mode": "lag", "max_lag_s": float(seconds)}})
    assert len(options_module._PARSED) == options_module._PARSED_MAX
    # The oldest went; parsed again it is an equal, new object.
    again = parse_options(_LAG)
    assert again == shared and again is not shared
