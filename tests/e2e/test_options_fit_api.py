"""Options that cannot apply to the stored recordings: a 422 at request time, naming the field."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.e2e.client import assert_problem

pytestmark = pytest.mark.timeout(120)


def _ids(recordings: dict[str, dict[str, Any]]) -> dict[str, str]:
    return {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"window": {"reference": {"start_s": 1e308}}}, "options.window.reference.start_s"),
        ({"window": {"candidate": {"end_s": 1e300}}}, "options.window.candidate.end_s"),
        ({"time": {"mode": "lag", "max_lag_s": 1e308}}, "options.time.max_lag_s"),
        ({"preprocess": {"lowpass": {"cutoff_hz": 1e308}}}, "options.preprocess.lowpass.cutoff_hz"),
    ],
)
def test_overflowing_numbers_are_422_naming_the_field(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], options: dict[str, Any], field: str
) -> None:
    response = api.post("/v1/comparisons", json={**_ids(recordings), "options": options})
    body = assert_problem(response, 422)
    assert [e["field"] for e in body["errors"]] == [field]


def test_a_window_past_the_end_of_the_recording_is_422(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    reference = recordings["reference"]
    duration_s = reference["frames"] / reference["rate_hz"]
    options = {"window": {"reference": {"start_s": duration_s + 1}}}
    response = api.post("/v1/comparisons", json={**_ids(recordings), "options": options})
    body = assert_problem(response, 422, "invalid_options")
    assert [e["field"] for e in body["errors"]] == ["options.window.reference.start_s"]
    assert "past the end of the reference" in body["errors"][0]["message"]


def test_a_cutoff_at_or_above_nyquist_is_422_for_one_comparison_and_for_a_batch_pair(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    rate = recordings["reference"]["rate_hz"]  # 50 Hz
    options = {"preprocess": {"lowpass": {"cutoff_hz": rate / 2}}}
    one = api.post("/v1/comparisons", json={**_ids(recordings), "options": options})
    body = assert_problem(one, 422, "invalid_options")
    assert [e["field"] for e in body["errors"]] == ["options.preprocess.lowpass.cutoff_hz"]
    assert "Nyquist" in body["errors"][0]["message"]
    fine = {"preprocess": {"lowpass": {"cutoff_hz": rate / 2 - 1}}}
    pairs = [_ids(recordings), _ids(recordings)]
    batch = api.post("/v1/batches", json={"pairs": pairs, "options": options})
    body = assert_problem(batch, 422, "invalid_batch")
    assert [e["field"] for e in body["errors"]] == [
        "pairs.0.preprocess.lowpass.cutoff_hz",
        "pairs.1.preprocess.lowpass.cutoff_hz",
    ]
    accepted = api.post("/v1/comparisons", json={**_ids(recordings), "options": fine})
    assert accepted.status_code == 202, accepted.text


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"spm": {"alpha": 0.05}}, "options.spm"),
        ({"spm": {}, "cycles": {"mode": "whole"}}, "options.spm"),
        ({"spm": {"alpha": True}, "cycles": {"mode": "auto"}}, "options.spm.alpha"),
        ({"spm": {"test": "anova1"}, "cycles": {"mode": "auto"}}, "options.spm.test"),
        ({"difference": "yes"}, "options.difference"),
    ],
)
def test_spm_without_cycles_is_422_naming_the_field(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], options: dict[str, Any], field: str
) -> None:
    response = api.post("/v1/comparisons", json={**_ids(recordings), "options": options})
    body = assert_problem(response, 422, "invalid_options")
    assert [e["field"] for e in body["errors"]] == [field]
    if field == "options.spm":
        assert "needs cycles.mode" in body["errors"][0]["message"]
