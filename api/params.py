"""Query parameters several listings share, typed once so the description states their rules."""

from __future__ import annotations

from typing import Annotated

from fastapi import Query

from services.pagination import MAX_CURSOR_LENGTH

# What the pagination encoder writes: URL-safe base64 without padding.
Cursor = Annotated[
    str | None,
    Query(
        min_length=1,
        max_length=MAX_CURSOR_LENGTH,
        pattern="^[A-Za-z0-9_-]+$",
        description="`next_cursor` of the previous page, as it was given; omit for the first",
    ),
]

__all__ = ["Cursor"]
