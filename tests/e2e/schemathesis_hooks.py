"""What the API description cannot say, told to schemathesis's generator (not to its checks).

A JSON Schema can say that a part is binary, not that its bytes must be a C3D
file; that a cursor is a string, not that it must be one the API handed out.
Generated "valid" requests would otherwise be invalid ones, and the positive
checks would fault the API for refusing them. So, for positive cases only:
file parts carry a real C3D file, JSON text parts a JSON object, and no
cursor is made up. Negative cases are left as generated: the API must refuse
them with a documented 4xx, and the checks see to that.

Loaded by ``st run`` through ``SCHEMATHESIS_HOOKS``; the file is named by
``C3DSIM_FUZZ_C3D``.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any

import schemathesis

_FILE_PARTS = ("file", "reference", "candidate")
_JSON_PARTS = ("metadata", "options")


def _is_json_object(value: Any) -> bool:
    try:
        return isinstance(json.loads(value), dict)
    except (TypeError, ValueError):
        return False


@schemathesis.hook
def map_case(context: Any, case: Any) -> Any:
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive:
        return case
    if isinstance(case.query, dict):
        case.query.pop("cursor", None)
        # Labels the comparison has: only the API knows them.
        case.query.pop("markers", None)
    if isinstance(case.headers, dict):
        for name in list(case.headers):
            if name.lower() == "idempotency-key":
                # A client makes a new key per request; reusing one for another
                # body is refused (422), as the Idempotency-Key draft says.
                case.headers[name] = uuid.uuid4().hex
    if isinstance(case.body, dict) and (case.media_type or "").startswith("multipart/"):
        sample = Path(os.environ["C3DSIM_FUZZ_C3D"]).read_bytes()
        for name in _FILE_PARTS:
            if name in case.body:
                case.body[name] = sample
        for name in _JSON_PARTS:
            if name in case.body and not _is_json_object(case.body[name]):
                case.body[name] = "{}"
    return case
