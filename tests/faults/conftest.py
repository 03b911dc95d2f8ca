"""Fault tests: real stacks, some of them broken on purpose (a worker killed, a server stopped).

Every HTTP client of these tests is made by ``client_of`` (one place to add
whatever a request must carry). ``stack`` is the run's shared healthy stack
(tests/conftest.py) for the tests that break nothing; a test that kills or
stops something starts its own.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import psycopg
import pytest

from tests.e2e.client import keyed_client, make_key, upload
from tests.e2e.stack import Stack

SAMPLE = "kineticstoolkit/data/c3d_test_suite/Sample01"

# Small limits, so that recovering a dead worker's comparison takes seconds.
FAST_RECOVERY = {
    "C3DSIM_TASK_TIME_LIMIT_S": "20",
    # Past the test's own span: only the sweeper may bring a killed worker's
    # comparison back. At 60 s, a new worker slow to start on a loaded machine
    # also got the old message redelivered and ran it a third time.
    "C3DSIM_VISIBILITY_TIMEOUT_S": "240",
    "C3DSIM_SWEEP_INTERVAL_S": "0.5",
    "C3DSIM_STUCK_QUEUED_AFTER_S": "2",
}


# The fault tests' own tenant: the shared stack also serves tests/e2e, whose
# default tenant must find its sample files uploaded first by itself (with its
# metadata), not deduplicated against an upload of these tests.
FAULTS_TENANT = "faults"


def client_of(stack: Stack, tenant: str = FAULTS_TENANT) -> httpx.Client:
    """A client of ``tenant`` (a new API key of it on every request)."""
    return keyed_client(stack.url, make_key(stack.database_url, tenant), timeout_s=30.0)


def upload_pair(api: httpx.Client, corpus: Path) -> tuple[str, str]:
    """The two sample recordings' ids (uploaded, or found again)."""
    ids = []
    for name in ("Eb015pi.c3d", "Eb015vr.c3d"):
        response = upload(api, corpus / SAMPLE / name)
        assert response.status_code in (200, 201), response.text
        ids.append(response.json()["id"])
    return ids[0], ids[1]


def sql(stack: Stack, query: str, *params: object) -> list[tuple[object, ...]]:
    """Rows of one read-only query, straight from PostgreSQL."""
    with psycopg.connect(stack.database_url, autocommit=True) as conn:
        return conn.execute(query, params).fetchall()  # type: ignore[arg-type]


@pytest.fixture(scope="session")
def stack(shared_stack: Stack) -> Stack:
    """The run's shared healthy stack (tests/conftest.py): these tests break nothing of it."""
    return shared_stack


def until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not {what} within {timeout_s} s")
        time.sleep(0.05)


@contextmanager
def hold_result_writes(stack: Stack) -> Iterator[None]:
    """While the block runs, a task that has computed its result waits to write it.

    An honest way to catch a comparison mid-run: the lock is PostgreSQL's own.
    """
    with psycopg.connect(stack.database_url) as blocker:
        blocker.execute("LOCK TABLE comparison_results IN EXCLUSIVE MODE")
        try:
            yield
        finally:
            blocker.rollback()


def status_of(stack: Stack, comparison_id: str) -> object:
    return sql(stack, "SELECT status FROM comparisons WHERE id = %s", comparison_id)[0][0]


def wait_until_writing(stack: Stack, comparison_id: str) -> None:
    """Until the comparison is ``running`` and its task waits on ``hold_result_writes``."""
    until(lambda: status_of(stack, comparison_id) == "running", 20, "running")
    until(
        lambda: (
            sql(
                stack,
                "SELECT count(*) FROM pg_locks WHERE NOT granted "
                "AND relation = 'comparison_results'::regclass",
            )[0][0]
            == 1
        ),
        10,
        "waiting to write its result",
    )
