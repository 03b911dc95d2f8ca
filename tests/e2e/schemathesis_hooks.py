"""What the API description cannot say, told to schemathesis's generator (not to its checks).

A JSON Schema can say that a part is binary, not that its bytes must be a C3D
file; that a cursor is a string, not that it must be one the API handed out.
Generated "valid" requests would otherwise be invalid ones, and the positive
checks would fault the API for refusing them. So, for positive cases only:
file parts carry a real C3D file, JSON text parts a JSON object, batch pairs
name the tenant's own recordings, an Idempotency-Key is new, no cursor or
marker label is made up, and options keep the rules that relate one field to
another (a minimum below its maximum, an end after its start) and leave out
what must fit the recordings (marker labels, windows, a low-pass cutoff
under their Nyquist frequency), none of which JSON Schema can state.
Negative cases are left as generated: the API must refuse them with a
documented 4xx, and the checks see to that.

The hook runs before every call, in every phase (examples, coverage,
fuzzing, stateful). Loaded by ``st run`` through ``SCHEMATHESIS_HOOKS``; the file is named by
``C3DSIM_FUZZ_C3D``; pairs are uploaded from ``C3DSIM_FUZZ_FILES`` to
``C3DSIM_FUZZ_URL`` with ``C3DSIM_FUZZ_KEY``.
"""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path
from typing import Any

import httpx
import schemathesis

from services.errors import InvalidOptions
from services.options import parse_options

_FILE_PARTS = ("file", "reference", "candidate")
_JSON_PARTS = ("metadata", "options")


def _is_json_object(value: Any) -> bool:
    try:
        return isinstance(json.loads(value), dict)
    except (TypeError, ValueError):
        return False


# The options rules JSON Schema cannot state (one field against another):
# their messages, from services.options' model validators.
_RELATIVE_RULES = (
    "min_period_s must be below max_period_s",
    "end_s must be after start_s",
    "mapped to the same candidate label",
    "rowing compares stroke by stroke",
    "rowing finds the cycles",
)
# Options that must fit the recordings compared: (section, field) left out.
_RECORDING_BOUND = (
    ("cycles", "marker"),
    ("rowing", "handle"),
    ("markers", "map"),
    ("markers", "subset"),
    ("markers", "weights"),
    ("preprocess", "lowpass"),
)


def _breaks_a_relative_rule(options: dict[str, Any]) -> bool:
    try:
        parse_options(options)
    except InvalidOptions as refused:
        return any(rule in error.message for error in refused.errors for rule in _RELATIVE_RULES)
    return False


def _applicable(options: dict[str, Any]) -> dict[str, Any]:
    if _breaks_a_relative_rule(options):
        return {}
    options.pop("window", None)
    for section, name in _RECORDING_BOUND:
        if isinstance(options.get(section), dict):
            options[section].pop(name, None)
    return options


def _fit_options(body: dict[str, Any]) -> None:
    options = body.get("options")
    if isinstance(options, dict):
        body["options"] = _applicable(options)
    elif isinstance(options, str) and _is_json_object(options):
        body["options"] = json.dumps(_applicable(json.loads(options)))


@schemathesis.hook
def before_call(context: Any, case: Any, kwargs: dict[str, Any]) -> None:
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive:
        return
    if isinstance(case.query, dict):
        case.query.pop("cursor", None)
        # Labels the comparison has: only the API knows them.
        case.query.pop("markers", None)
    if case.headers is not None and "Idempotency-Key" in case.headers:
        # A client makes a new key per request; reusing one for another body
        # is refused (422), as the Idempotency-Key draft says.
        case.headers["Idempotency-Key"] = uuid.uuid4().hex
    if not isinstance(case.body, dict):
        return
    if isinstance(case.body.get("pairs"), list):
        # Pairs must name recordings the tenant has now (a fuzzed DELETE may
        # have removed the last ones): upload them again, the same bytes.
        reference, candidate = _recordings()
        case.body["pairs"] = [
            {"reference_id": reference, "candidate_id": candidate} for _ in case.body["pairs"]
        ]
    if (case.media_type or "").startswith("multipart/"):
        sample = Path(os.environ["C3DSIM_FUZZ_C3D"]).read_bytes()
        for name in _FILE_PARTS:
            if name in case.body:
                case.body[name] = sample
        for name in _JSON_PARTS:
            if name in case.body and not _is_json_object(case.body[name]):
                case.body[name] = "{}"
    _fit_options(case.body)
    _keep_as_generated(case)


def _recordings() -> tuple[str, str]:
    ids = []
    with httpx.Client(
        base_url=os.environ["C3DSIM_FUZZ_URL"],
        headers={"Authorization": f"Bearer {os.environ['C3DSIM_FUZZ_KEY']}"},
        timeout=60,
    ) as client:
        for path in os.environ["C3DSIM_FUZZ_FILES"].split(os.pathsep):
            with open(path, "rb") as file:
                stored = client.post("/v1/recordings", files={"file": (Path(path).name, file)})
            stored.raise_for_status()
            ids.append(stored.json()["id"])
    return ids[0], ids[1]


def _keep_as_generated(case: Any) -> None:
    """Take the edited case as the generated one: it is still valid, by construction.

    Otherwise schemathesis revalidates an edited case, and its validator takes a
    binary part's bytes for a non-string: a valid upload would be judged a
    negative case that the API wrongly accepted.
    """
    case._sync_validated_hashes()
