"""Parsers of text from outside never fail with anything but their own refusal.

Property tests (hypothesis): cursors, form JSON (metadata, options) and the
``Prefer`` header, on arbitrary and on adversarial input (deep nesting, huge
numbers, NUL characters). The known cases of issue 12 are checked by name too.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import uuid
from datetime import UTC, datetime
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from api.comparisons import MAX_WAIT_S, requested_wait_s
from services.db.models import RecordingRow
from services.errors import InvalidCursor
from services.json_text import MAX_DEPTH, JSONTextError, nesting_depth, parse_json
from services.pagination import SortKey, _decode, _encode

TIME_KEY = SortKey("-created_at", RecordingRow.created_at, True, "time", False)
NUMBER_KEY = SortKey("pearson", RecordingRow.frames, False, "number", True)


def cursor_of(document: Any) -> str:
    raw = document if isinstance(document, bytes) else json.dumps(document).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def json_values(max_leaves: int = 20) -> st.SearchStrategy[Any]:
    scalars = st.none() | st.booleans() | st.integers() | st.floats() | st.text()
    return st.recursive(
        scalars,
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(), inner, max_size=4),
        max_leaves=max_leaves,
    )


@pytest.mark.parametrize(
    "document",
    [
        {"s": "pearson", "v": 10**400, "i": str(uuid.uuid4())},  # OverflowError in float()
        b"[" * 3000 + b"]" * 3000,  # RecursionError in json.loads
        b'{"s": "pearson", "v": ' + b"[" * 3000 + b"]" * 3000 + b', "i": "x"}',
        {"s": "pearson", "v": 1.0, "i": 7},
        {"s": "pearson", "v": 1.0, "i": ["x"]},
        b'{"s": "pearson", "v": NaN, "i": "00000000-0000-0000-0000-000000000000"}',
    ],
)
def test_the_hostile_cursors_of_issue_12_are_invalid_cursors(document: Any) -> None:
    with pytest.raises(InvalidCursor):
        _decode(cursor_of(document), NUMBER_KEY)


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=600) | st.binary(max_size=400).map(cursor_of))
def test_any_cursor_decodes_or_is_an_invalid_cursor(cursor: str) -> None:
    for key in (TIME_KEY, NUMBER_KEY):
        try:
            value, last_id = _decode(cursor, key)
        except InvalidCursor:
            continue
        assert isinstance(last_id, uuid.UUID)
        assert value is None or isinstance(value, datetime) or math.isfinite(value)


@settings(max_examples=200, deadline=None)
@given(json_values().map(lambda v: {"s": "pearson", "v": v, "i": str(uuid.uuid4())}))
def test_any_cursor_document_decodes_or_is_an_invalid_cursor(document: Any) -> None:
    try:
        value, _ = _decode(cursor_of(document), NUMBER_KEY)
    except InvalidCursor:
        return
    assert value is None or math.isfinite(value)


@settings(max_examples=100, deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False), st.uuids())
def test_a_cursor_we_hand_out_decodes_to_what_it_encoded(value: float, row_id: uuid.UUID) -> None:
    assert _decode(_encode(NUMBER_KEY, value, row_id), NUMBER_KEY) == (value, row_id)
    moment = datetime(2026, 12, 17, 12, 0, tzinfo=UTC)
    assert _decode(_encode(TIME_KEY, moment, row_id), TIME_KEY) == (moment, row_id)


@pytest.mark.parametrize(
    "text",
    [
        "[" * 20_000 + "]" * 20_000,
        '{"a":' * 10_000 + "1" + "}" * 10_000,
        '{"x": NaN}',
        '{"x": 1e400}',
        '{"x": -Infinity}',
        '{"x": ' + "9" * 5000 + "}",
    ],
)
def test_the_hostile_metadata_of_issue_12_is_refused_with_a_reason(text: str) -> None:
    with pytest.raises(JSONTextError) as refused:
        parse_json(text)
    assert str(refused.value)


@settings(max_examples=300, deadline=None)
@given(json_values(max_leaves=40))
def test_parse_json_reads_what_json_dumps_wrote_within_the_bounds(value: Any) -> None:
    text = json.dumps(value)
    try:
        parsed = parse_json(text)
    except JSONTextError:
        # Only for the reasons it is there for.
        assert nesting_depth(text) > MAX_DEPTH or "NaN" in text or "Infinity" in text
        return
    assert json.dumps(parsed) == text


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet='[]{}"\\:,0123456789.eE-+ abcnulltruefalse', max_size=300))
def test_parse_json_never_fails_otherwise_on_json_like_noise(text: str) -> None:
    with contextlib.suppress(JSONTextError):
        parse_json(text)


def test_nesting_depth_ignores_brackets_inside_strings() -> None:
    assert nesting_depth('{"a": "[[[[{{{{", "b": [[1]]}') == 3
    assert nesting_depth(r'["\"[[["]') == 1


@pytest.mark.parametrize(
    ("header", "expected"),
    [
        ("wait=nan", 0.0),
        ("wait=NaN", 0.0),
        ("wait=inf", MAX_WAIT_S),
        ("wait=-inf", 0.0),
        ("wait=-5", 0.0),
        ("wait=1e999", MAX_WAIT_S),
        ("wait=2.5", 2.5),
        ('respond-async, wait="3"', 3.0),
        ("wait=", 0.0),
    ],
)
def test_prefer_wait_is_finite_and_bounded(header: str, expected: float) -> None:
    assert requested_wait_s(header) == expected


@settings(max_examples=500, deadline=None)
@given(st.text(max_size=200))
def test_any_prefer_header_gives_a_wait_within_the_bounds(header: str) -> None:
    wait_s = requested_wait_s(header)
    assert math.isfinite(wait_s) and 0.0 <= wait_s <= MAX_WAIT_S
