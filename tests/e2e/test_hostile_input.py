"""Hostile input: 200 mutated C3D files in a row, each answered 2xx or 4xx in time, never 5xx.

The mutants are bit flips (mostly in the header and parameter section, where
they hurt most) and truncations of a few small real files, made in memory from
a fixed seed, so a failure can be replayed. They are uploaded as a tenant of
their own, so that whatever is stored does not disturb the other tests.
The chunked upload over the limit (413, no temp file left) is
``test_bad_uploads.py::test_an_upload_over_the_limit_answers_413_while_streaming``.
"""

from __future__ import annotations

import random
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Final

import httpx
import pytest

from tests.e2e.client import compare_ids, keyed_client, make_key
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(240)

SOURCES: Final = (
    "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d",  # PC, int16
    "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015vi.c3d",  # DEC, int16
    "kineticstoolkit/data/c3d_test_suite/Sample02/pc_real.c3d",  # PC, float
    "kineticstoolkit/data/c3d_test_suite/Sample02/dec_real.c3d",  # DEC, float
)
SEED: Final = 20261213
MUTANTS: Final = 200
ANSWER_WITHIN_S: Final = 10.0
# The header block and the first parameter blocks.
_HEAD_BYTES: Final = 4096
_KINDS: Final = ("flip-head", "flip-anywhere", "truncate", "flip-head-and-truncate")


def mutants(sources: list[bytes], count: int, seed: int) -> Iterator[tuple[str, bytes]]:
    """``count`` (name, bytes) mutants of ``sources``, the same for the same seed."""
    rng = random.Random(seed)
    for index in range(count):
        data = bytearray(sources[index % len(sources)])
        kind = rng.choice(_KINDS)
        if kind.startswith("flip"):
            span = len(data) if kind == "flip-anywhere" else min(len(data), _HEAD_BYTES)
            for _ in range(rng.randint(1, 16)):
                data[rng.randrange(span)] ^= 1 << rng.randrange(8)
        if kind.endswith("truncate"):
            del data[rng.randrange(1, len(data)) :]
        yield f"mutant-{index:03d}-{kind}.c3d", bytes(data)


@pytest.fixture(scope="module")
def hostile_api(stack: Stack) -> Iterator[httpx.Client]:
    with keyed_client(stack.url, make_key(stack.database_url, "hostile")) as client:
        yield client


def test_two_hundred_mutated_files_answer_in_time_and_never_5xx(
    hostile_api: httpx.Client,
    stack: Stack,
    corpus: Path,
    report: Callable[[str], None],
) -> None:
    originals = [(corpus / name).read_bytes() for name in SOURCES]
    sources = []
    for name, data in zip(SOURCES, originals, strict=True):
        stored = hostile_api.post("/v1/recordings", files={"file": (Path(name).name, data)})
        assert stored.status_code in (200, 201), stored.text
        sources.append(stored.json()["id"])

    statuses: Counter[int] = Counter()
    codes: Counter[str] = Counter()
    accepted: list[tuple[str, str]] = []  # (mutant's id, its source's id)
    slowest = 0.0
    for index, (name, data) in enumerate(mutants(originals, MUTANTS, SEED)):
        began = time.monotonic()
        response = hostile_api.post("/v1/recordings", files={"file": (name, data)})
        took = time.monotonic() - began
        slowest = max(slowest, took)
        statuses[response.status_code] += 1
        assert response.status_code < 500, f"{name}: {response.status_code} {response.text}"
        assert response.status_code in (200, 201) or 400 <= response.status_code < 500
        assert took < ANSWER_WITHIN_S, f"{name}: answered after {took:.1f} s"
        body: dict[str, Any] = response.json()
        if response.status_code >= 400:
            assert "Traceback" not in response.text
            codes[body["code"]] += 1
        elif response.status_code == 201:
            accepted.append((body["id"], sources[index % len(sources)]))
    report(
        f"hostile input: {MUTANTS} mutants, answers {dict(sorted(statuses.items()))}, "
        f"codes {dict(codes.most_common())}, slowest {slowest:.2f} s"
    )

    assert stack.alive()
    assert hostile_api.get("/healthz").status_code == 200
    assert hostile_api.get("/readyz").status_code == 200
    assert stack.upload_temp_files() == []
    # What the reader accepted may hold any numbers: the worker still ends each comparison
    # with a result or a reason, and survives.
    for mutant_id, source_id in accepted[:10]:
        done = compare_ids(hostile_api, source_id, mutant_id)
        assert done["status"] in ("succeeded", "failed"), done
        if done["status"] == "failed":
            assert done["error"]["code"] != "internal_error", done
    healthy = compare_ids(hostile_api, sources[0], sources[1])
    assert healthy["status"] == "succeeded"
    assert stack.alive()


@pytest.mark.parametrize(
    ("method", "path", "request_options"),
    [
        ("POST", "/v1/recordings", {"data": {"subject": "a\x00b"}}),
        ("POST", "/v1/recordings", {"data": {"metadata": '{"note": "a\\u0000b"}'}}),
        ("POST", "/v1/recordings", {"data": {"metadata": '{"\\ud800": 1}'}}),
        ("GET", "/v1/recordings", {"params": {"subject": "a\x00"}}),
        ("GET", "/v1/recordings", {"params": {"tag": "a\x00"}}),
        ("GET", "/v1/recordings", {"params": {"session": "a\x00"}}),
        ("GET", "/v1/comparisons", {"params": {"subject": "a\x00"}}),
        ("POST", "/v1/erasures", {"json": {"subject": "a\x00"}}),
    ],
)
def test_text_the_database_cannot_hold_answers_422(
    hostile_api: httpx.Client,
    corpus: Path,
    method: str,
    path: str,
    request_options: dict[str, Any],
) -> None:
    # PostgreSQL text and JSONB hold no NUL and no unpaired surrogate.
    options = dict(request_options)
    if path == "/v1/recordings" and method == "POST":
        data = (corpus / SOURCES[0]).read_bytes()
        # Bytes no one uploaded yet: a known file would be answered 200 before any field is used.
        options["files"] = {"file": ("x.c3d", data + method.encode() + str(options).encode())}
    response = hostile_api.request(method, path, **options)
    assert response.status_code == 422, response.text
    assert response.json()["code"] == "validation_error"


def test_a_nul_in_the_client_file_name_is_dropped(hostile_api: httpx.Client, corpus: Path) -> None:
    data = (corpus / SOURCES[2]).read_bytes() + b"\x00filename-test"
    response = hostile_api.post("/v1/recordings", files={"file": ("../a\x00b.c3d", data)})
    assert response.status_code in (200, 201), response.text
    assert "\x00" not in (response.json()["filename"] or "")
