"""Keyset pagination: pages in a stable order, and an opaque cursor to the next one.

A cursor is URL-safe base64 of ``{"s": sort, "v": last value, "i": last id}``.
The order is the sort column (NULLs last, in either direction), then the row
id in the same direction, so that ties never repeat or skip rows between pages,
even while new rows arrive.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Final, Generic, Literal, TypeVar

from sqlalchemy import ColumnElement, Select, and_, literal, or_, tuple_
from sqlalchemy.orm import InstrumentedAttribute, Session

from services.errors import InvalidCursor
from services.json_text import parse_json

T = TypeVar("T")
MAX_LIMIT: Final = 500
# Ours are about 100 characters; a sort value (a time, a number) is short.
MAX_CURSOR_LENGTH: Final = 512


@dataclass(frozen=True, slots=True)
class Page(Generic[T]):
    items: list[T]
    next_cursor: str | None  # None on the last page


@dataclass(frozen=True, slots=True)
class SortKey:
    """``column`` ascending or descending; ``kind`` says how its value goes into a cursor."""

    name: str  # as the caller spells it, "-created_at", "pearson"
    column: InstrumentedAttribute[Any]
    descending: bool
    kind: Literal["time", "number"]
    nullable: bool


def fetch_page(
    session: Session,
    query: Select[T],
    *,
    key: SortKey,
    id_column: InstrumentedAttribute[uuid.UUID],
    cursor: str | None,
    limit: int,
) -> Page[T]:
    """One page of ``query`` (a select of one entity) in ``key``'s order, after ``cursor``."""
    limit = max(1, min(limit, MAX_LIMIT))
    column = key.column
    if key.descending:
        query = query.order_by(column.desc().nulls_last(), id_column.desc())
    else:
        query = query.order_by(column.asc().nulls_last(), id_column.asc())
    if cursor is not None:
        value, last_id = _decode(cursor, key)
        query = query.where(_after(key, id_column, value, last_id))
    rows = list(session.scalars(query.limit(limit + 1)))
    if len(rows) <= limit:
        return Page(items=rows, next_cursor=None)
    items = rows[:limit]
    last = items[-1]
    return Page(
        items=items,
        next_cursor=_encode(key, getattr(last, column.key), getattr(last, id_column.key)),
    )


def _after(
    key: SortKey,
    id_column: InstrumentedAttribute[uuid.UUID],
    value: datetime | float | None,
    last_id: uuid.UUID,
) -> ColumnElement[bool]:
    column = key.column
    if value is None:
        # Only NULLs follow a NULL (they sort last either way).
        later_id = id_column < last_id if key.descending else id_column > last_id
        return and_(column.is_(None), later_id)
    here = tuple_(column, id_column)
    there = tuple_(literal(value, column.type), literal(last_id, id_column.type))
    later = here < there if key.descending else here > there
    return or_(later, column.is_(None)) if key.nullable else later


def _encode(key: SortKey, value: Any, row_id: uuid.UUID) -> str:
    if isinstance(value, datetime):
        value = value.isoformat()
    document = {"s": key.name, "v": value, "i": str(row_id)}
    raw = json.dumps(document, separators=(",", ":")).encode()
    return base64.urlsafe_b64encode(raw).decode().rstrip("=")


def _decode(cursor: str, key: SortKey) -> tuple[datetime | float | None, uuid.UUID]:
    # A cursor is untrusted text: bounded in length (ours are ~100 characters)
    # and in nesting before it is parsed, its number finite (services.json_text).
    if len(cursor) > MAX_CURSOR_LENGTH:
        raise InvalidCursor()
    try:
        padded = cursor + "=" * (-len(cursor) % 4)
        document = parse_json(base64.urlsafe_b64decode(padded.encode()), max_depth=1)
        if not isinstance(document, dict) or document.get("s") != key.name:
            raise InvalidCursor()
        last_id = uuid.UUID(document["i"])
        value = document["v"]
        if value is None and key.nullable:
            return None, last_id
        if key.kind == "time":
            moment = datetime.fromisoformat(value)
            if moment.tzinfo is None:
                raise InvalidCursor()
            return moment, last_id
        if isinstance(value, int | float) and not isinstance(value, bool):
            number = float(value)
            if math.isfinite(number):
                return number, last_id
    except (binascii.Error, ValueError, OverflowError, KeyError, TypeError, AttributeError):
        raise InvalidCursor() from None
    raise InvalidCursor()
