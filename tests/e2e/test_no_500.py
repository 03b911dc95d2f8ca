"""The inputs issue 12 found answering 500: each is now a 4xx problem naming the field.

Against the real stack: hostile cursors, hostile upload metadata, a NUL in
every string of a request that reaches PostgreSQL, and ``Prefer: wait`` that
is not a usable number.
"""

from __future__ import annotations

import base64
import json
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e.client import assert_problem, compare_ids, upload

pytestmark = pytest.mark.timeout(120)


def cursor_of(raw: bytes) -> str:
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


HUGE_NUMBER = cursor_of(
    json.dumps({"s": "pearson", "v": int("9" * 400), "i": str(uuid.uuid4())}).encode()
)
HUGE_TIME = cursor_of(
    json.dumps({"s": "-created_at", "v": int("9" * 400), "i": str(uuid.uuid4())}).encode()
)
DEEP = cursor_of(b"[" * 3000 + b"]" * 3000)


def names(body: dict[str, Any]) -> list[str]:
    return [error["field"] for error in body.get("errors", [])]


@pytest.mark.parametrize("cursor", [HUGE_NUMBER, HUGE_TIME, DEEP], ids=["number", "time", "deep"])
@pytest.mark.parametrize(
    ("path", "sort"),
    [("/v1/comparisons", "pearson"), ("/v1/comparisons", "-created_at"), ("/v1/recordings", None)],
)
def test_a_hostile_cursor_is_a_422_naming_the_cursor(
    api: httpx.Client, path: str, sort: str | None, cursor: str
) -> None:
    params = {"cursor": cursor, **({"sort": sort} if sort else {})}
    body = assert_problem(api.get(path, params=params), 422)
    assert names(body) == ["cursor"], body


@pytest.mark.parametrize(
    "metadata",
    ["[" * 20_000 + "]" * 20_000, '{"a":' * 10_000 + "1" + "}" * 10_000, '{"x": NaN}'],
    ids=["20000-brackets", "10000-objects", "nan"],
)
def test_hostile_metadata_is_a_422_naming_metadata(
    api: httpx.Client, reference_file: Path, metadata: str
) -> None:
    body = assert_problem(upload(api, reference_file, data={"metadata": metadata}), 422)
    assert names(body) == ["metadata"], body


def test_a_nul_in_the_options_is_a_422_naming_the_field(
    api: httpx.Client, recordings: dict[str, dict[str, Any]]
) -> None:
    ids = {
        "reference_id": recordings["reference"]["id"],
        "candidate_id": recordings["candidate"]["id"],
    }
    for options, field in (
        (
            {"cycles": {"mode": "events", "event_label": "Foot\x00Strike"}},
            "options.cycles.event_label",
        ),
        ({"markers": {"subset": ["LASI\x00"]}}, "options.markers.subset.0"),
    ):
        response = api.post("/v1/comparisons", json={**ids, "options": options})
        body = assert_problem(response, 422)
        assert names(body) == [field], body
        assert "NUL" in body["detail"]


@pytest.mark.parametrize(
    ("request_body", "field"),
    [
        ({"selection": {"algorithm_version_not": "v\x001"}}, "selection.algorithm_version_not"),
        ({"selection": {"subject": "a\x00"}}, "selection.subject"),
        ({"reparse": {"subject": "a\x00b"}}, "reparse.subject"),
        ({"reparse": {"reader_version_not": "\x00"}}, "reparse.reader_version_not"),
        ({"pairs": [{"reference_id": str(uuid.uuid4()), "candidate_id": str(uuid.uuid4())}],
          "options": {"cycles": {"marker": "\x00"}}}, "options.cycles.marker"),
    ],
)  # fmt: skip
def test_a_nul_in_a_batch_is_a_422_naming_the_field(
    api: httpx.Client, request_body: dict[str, Any], field: str
) -> None:
    body = assert_problem(api.post("/v1/batches", json=request_body), 422)
    assert any(name.startswith(field) for name in names(body)), body


def test_a_nul_in_an_erasure_is_a_422_naming_the_subject(api: httpx.Client) -> None:
    body = assert_problem(api.post("/v1/erasures", json={"subject": "zed\x00"}), 422)
    assert names(body) == ["subject"], body


@pytest.mark.parametrize(
    ("prefer", "applied"),
    [("wait=nan", None), ("wait=-1", None), ("wait=inf", "wait=30"), ("wait=1e999", "wait=30")],
)
def test_prefer_wait_that_is_no_usable_number_is_ignored_or_clamped(
    api: httpx.Client, recordings: dict[str, dict[str, Any]], prefer: str, applied: str | None
) -> None:
    done = compare_ids(api, recordings["reference"]["id"], recordings["candidate"]["id"])
    response = api.get(f"/v1/comparisons/{done['id']}", headers={"Prefer": prefer})
    assert response.status_code == 200, response.text
    # A finished comparison answers at once, whatever the wait.
    assert response.headers.get("preference-applied") == applied
