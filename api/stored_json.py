"""JSON answers encoded once: orjson for what the API builds, stored text spliced as it is.

A finished comparison's result is JSON text in PostgreSQL already
(``result::text``): it is sent between the bytes of the envelope the API
builds, never parsed into Python objects and encoded again.
"""

from __future__ import annotations

from typing import Any, Final

import orjson
from fastapi.responses import JSONResponse

# As pydantic writes them: UTC as "Z", keys of non-str types as strings.
_OPTIONS: Final = orjson.OPT_UTC_Z | orjson.OPT_NON_STR_KEYS


def dumps(content: Any) -> bytes:
    return orjson.dumps(content, option=_OPTIONS)


class FastJSONResponse(JSONResponse):
    """A ``JSONResponse`` encoded by orjson (its ``.body`` as the idempotency store reads it)."""

    def render(self, content: Any) -> bytes:
        return dumps(content)


def with_stored(envelope: dict[str, Any], name: str, stored_json: str | None) -> bytes:
    """``envelope`` encoded, with ``name`` set to the stored JSON text (or null), unparsed.

    ``name`` must not be a key of ``envelope``; it is added last.
    """
    head = dumps(envelope)
    value = b"null" if stored_json is None else stored_json.encode()
    return b"".join((head[:-1], b',"', name.encode(), b'":', value, b"}"))
