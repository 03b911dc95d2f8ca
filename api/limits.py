"""How large a request body each route accepts, known from the request line and headers alone.

The gate (``api.gate``) applies these before any of the body is read: a
declared ``Content-Length`` over the limit answers 413 at once, and a body
without one (chunked) is counted as it arrives and stopped at the limit.
The endpoints keep their own, finer limits (per file, per form field); these
are the outer bound that no route can forget.
"""

from __future__ import annotations

from typing import Final

from starlette.exceptions import HTTPException

from services.settings import Settings

# JSON bodies without options: a webhook, an erasure.
JSON_LIMIT_BYTES: Final = 64 * 1024
# With options (a comparison, a batch): the largest valid options, 1,000 marker
# pairs in the map plus a subset and weights of 255-character labels, written
# with \u escapes, come to about 4 MiB.
OPTIONS_JSON_LIMIT_BYTES: Final = 4 * 2**20
# Room for the boundaries, part headers and text fields around the files of a form.
FORM_OVERHEAD_BYTES: Final = 2**20
# A batch item written out as JSON (`{"reference_id": "...", "candidate_id": "..."}`,
# about 90 bytes compact), with room for indentation.
_BATCH_ITEM_BYTES: Final = 256

_UPLOAD_FILES: Final = {"/v1/recordings": 1, "/v1/comparisons": 2}


class BodyTooLarge(HTTPException):
    """The body is, or has grown, larger than its route accepts (answered 413)."""

    def __init__(self, limit_bytes: int) -> None:
        super().__init__(413, f"the request body exceeds {limit_bytes} bytes")
        self.limit_bytes = limit_bytes


def body_limit_bytes(*, path: str, content_type: str, settings: Settings) -> int:
    """The largest body a request to ``path`` with this ``Content-Type`` may send."""
    files = _UPLOAD_FILES.get(path.rstrip("/"))
    if files is not None and content_type.startswith("multipart/"):
        return settings.upload_limit_bytes * files + FORM_OVERHEAD_BYTES
    if path.rstrip("/") == "/v1/batches":
        return OPTIONS_JSON_LIMIT_BYTES + settings.batch_max_items * _BATCH_ITEM_BYTES
    if path.rstrip("/") == "/v1/comparisons":
        return OPTIONS_JSON_LIMIT_BYTES
    return JSON_LIMIT_BYTES


__all__ = [
    "FORM_OVERHEAD_BYTES",
    "JSON_LIMIT_BYTES",
    "OPTIONS_JSON_LIMIT_BYTES",
    "BodyTooLarge",
    "body_limit_bytes",
]
