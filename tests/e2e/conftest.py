"""One real stack for the end-to-end tests: PostgreSQL, Redis, uvicorn and a Celery worker.

It is the run's shared stack (tests/conftest.py), started once per test
process and stopped at the end, children first. The upload limit is small
(8 MiB) so that the 413 test does not have to send hundreds of megabytes.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e.client import keyed_client, make_key, upload
from tests.e2e.stack import SHARED_PARSE_TIMEOUT_S, SHARED_UPLOAD_LIMIT_BYTES, Stack

UPLOAD_LIMIT_BYTES = SHARED_UPLOAD_LIMIT_BYTES
PARSE_TIMEOUT_S = SHARED_PARSE_TIMEOUT_S
SAMPLE = "kineticstoolkit/data/c3d_test_suite/Sample01"
OTHER_TENANT = "lab-b"


@pytest.fixture(scope="session")
def stack(shared_stack: Stack) -> Stack:
    # A hanging reader is stopped after PARSE_TIMEOUT_S, then tried once more
    # and the fallback reader takes over: a hostile file is answered within 10 s.
    return shared_stack


@pytest.fixture(scope="session")
def api_key(stack: Stack) -> str:
    """A key of the default tenant."""
    return make_key(stack.database_url)


@pytest.fixture(scope="session")
def api(stack: Stack, api_key: str) -> Iterator[httpx.Client]:
    """A client of the default tenant (its key on every request)."""
    with keyed_client(stack.url, api_key) as client:
        yield client


@pytest.fixture(scope="session")
def other_tenant_key(stack: Stack) -> str:
    return make_key(stack.database_url, OTHER_TENANT)


@pytest.fixture(scope="session")
def other_tenant_api(stack: Stack, other_tenant_key: str) -> Iterator[httpx.Client]:
    """A client of another tenant, who must see nothing of the default tenant's."""
    with keyed_client(stack.url, other_tenant_key) as client:
        yield client


@pytest.fixture(scope="session")
def anonymous_api(stack: Stack) -> Iterator[httpx.Client]:
    """A client without a key."""
    with httpx.Client(base_url=stack.url, timeout=60.0) as client:
        yield client


@pytest.fixture(scope="session")
def reference_file(corpus: Path) -> Path:
    return corpus / SAMPLE / "Eb015pi.c3d"


@pytest.fixture(scope="session")
def candidate_file(corpus: Path) -> Path:
    return corpus / SAMPLE / "Eb015vr.c3d"


@pytest.fixture(scope="session")
def recordings(
    api: httpx.Client, reference_file: Path, candidate_file: Path
) -> dict[str, dict[str, Any]]:
    """The two sample files, uploaded once (with metadata on the reference)."""
    reference = upload(
        api,
        reference_file,
        data={"subject": "athlete-7", "session": "2026-12-01", "tags": "gait,barefoot"},
    )
    candidate = upload(api, candidate_file, data={"subject": "athlete-8", "tags": ["gait"]})
    assert reference.status_code in (200, 201), reference.text
    assert candidate.status_code in (200, 201), candidate.text
    return {"reference": reference.json(), "candidate": candidate.json()}
