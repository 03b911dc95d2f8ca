"""One real stack for the client's tests (PostgreSQL, Redis, uvicorn, a Celery worker).

Shared by every module here (package scope: the stack takes seconds to start,
and the 2-core machines run it beside everything else). Tests keep apart by
tenant: each that counts recordings uses a tenant of its own.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from client import Backoff, C3DSimClient
from tests.conftest import CORPUS
from tests.e2e.client import make_key
from tests.e2e.stack import Stack, running_stack

SAMPLE = CORPUS / "kineticstoolkit/data/c3d_test_suite/Sample01"
REFERENCE = SAMPLE / "Eb015pi.c3d"
CANDIDATE = SAMPLE / "Eb015vr.c3d"
# Quick retries: the tests' transient failures are staged, nothing to wait out.
FAST_BACKOFF = Backoff(base_s=0.01, cap_s=0.05)


@pytest.fixture(scope="package")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with running_stack(
        tmp_path_factory.mktemp("client-stack"),
        worker_concurrency=1,
        # Long enough for the corpus's largest files on a busy machine; a
        # reader that hangs is still stopped and the fallback reader tried.
        env={"C3DSIM_PARSE_TIMEOUT_S": "15"},
    ) as running:
        yield running


@pytest.fixture(scope="package")
def new_tenant_key(stack: Stack) -> Callable[[str], str]:
    """A key of a new tenant (named after ``label``), who has stored nothing yet."""

    def make(label: str) -> str:
        return make_key(stack.database_url, f"{label}-{uuid.uuid4().hex[:8]}")

    return make


@pytest.fixture(scope="package")
def api_key(new_tenant_key: Callable[[str], str]) -> str:
    return new_tenant_key("client")


@pytest.fixture(scope="package")
def client(stack: Stack, api_key: str) -> Iterator[C3DSimClient]:
    with C3DSimClient(stack.url, api_key, backoff=FAST_BACKOFF) as c3dsim:
        yield c3dsim


def c3d_files(root: Path) -> list[Path]:
    """Every *.c3d under root, any case: counted independently of the code under test."""
    return [p for p in root.rglob("*") if p.is_file() and p.suffix.lower() == ".c3d"]
