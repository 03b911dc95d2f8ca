"""One tenant's hostile uploads do not stall another tenant's (issue 12, finding 1).

Real stack (PostgreSQL, Redis, uvicorn, a worker) with two parse slots of
which a tenant may hold one. Tenant A keeps four uploads of files that spin
the reader in flight (found by mutating a real gait file, see
``tests/hostile_c3d.py``); tenant B uploads distinct valid gait files meanwhile.
The p95 of B's uploads is what ``benchmarks/bench_parse_fairness.py`` prints;
here only a generous liveness bound is asserted.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.e2e.client import PROBLEM, keyed_client, make_key
from tests.e2e.fairness import FAIR_ENV, flooding, gait_files, timed_uploads
from tests.e2e.stack import Stack, running_stack
from tests.hostile_c3d import hostile_files

pytestmark = pytest.mark.timeout(300)

LIVENESS_S = 10.0  # far above the ~0.2 s a gait file takes; 28 s before the fix


@pytest.fixture(scope="module")
def fair_stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    with running_stack(tmp_path_factory.mktemp("fair"), env=FAIR_ENV) as stack:
        yield stack


@pytest.fixture(scope="module")
def hostile(corpus: Path, tmp_path_factory: pytest.TempPathFactory) -> list[bytes]:
    return hostile_files(corpus, tmp_path_factory.mktemp("hunt"), 4)


def _wait_until_reading(stack: Stack, timeout_s: float = 30.0) -> None:
    """Until A's first file is in a reader (its slot held), so B's uploads overlap it."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(r.get("msg") == "C3D reader timed out" for r in stack.log_records()):
            return
        time.sleep(0.05)
    raise AssertionError("tenant A's hostile upload never reached the reader")


def test_a_tenants_hostile_uploads_leave_another_tenants_uploads_alive(
    fair_stack: Stack, hostile: list[bytes], corpus: Path
) -> None:
    key_a = make_key(fair_stack.database_url, "tenant-a")
    key_b = make_key(fair_stack.database_url, "tenant-b")
    valid = gait_files(corpus, 8)
    assert len(valid) == 8
    with (
        flooding(fair_stack.url, key_a, hostile) as flood,
        keyed_client(fair_stack.url, key_b) as tenant_b,
    ):
        _wait_until_reading(fair_stack)
        timings = timed_uploads(tenant_b, valid)
        still_flooding = flood.in_flight()
    # B's uploads ran while A's were in flight: A's four, read one at a time,
    # take at least four times the part of a budget the primary reader gets.
    assert still_flooding >= 1
    for seconds, response in timings:
        assert response.status_code == 201, response.text
        assert seconds < LIVENESS_S, (seconds, response.json()["filename"])
    assert len(flood.answers) == 4
    for answer in flood.answers:
        assert answer.status_code == 422, answer.text
        assert answer.headers["content-type"] == PROBLEM
        body = answer.json()
        assert body["code"] == "reader_timeout"
        # The budget follows the file's size: 3 s + 0.5 s/MB for 690 KB, not 30 s.
        size_mb = len(hostile[0]) / 2**20
        assert f"the {3 + 0.5 * size_mb:.3g} s allowed for this file" in body["detail"]


def test_a_tenant_past_its_queue_is_told_to_retry_later(
    fair_stack: Stack, hostile: list[bytes]
) -> None:
    key = make_key(fair_stack.database_url, "tenant-c")
    # Five at once: one is read, three wait (the queue), the fifth is refused.
    five = [*hostile, hostile[0] + b"x"]
    with flooding(fair_stack.url, key, five) as flood:
        pass
    statuses = sorted(a.status_code for a in flood.answers)
    assert statuses == [422, 422, 422, 422, 429], [a.text for a in flood.answers]
    (refused,) = [a for a in flood.answers if a.status_code == 429]
    assert refused.headers["content-type"] == PROBLEM
    assert refused.json()["code"] == "parse_queue_full"
    assert int(refused.headers["retry-after"]) >= 1


def test_identical_bytes_are_answered_from_storage_without_waiting(
    fair_stack: Stack, hostile: list[bytes], corpus: Path
) -> None:
    key = make_key(fair_stack.database_url, "tenant-d")
    (path,) = gait_files(corpus, 1)
    with keyed_client(fair_stack.url, key) as client:
        first = client.post("/v1/recordings", files={"file": (path.name, path.read_bytes())})
        assert first.status_code == 201, first.text
        with flooding(fair_stack.url, key, hostile):
            again = client.post("/v1/recordings", files={"file": (path.name, path.read_bytes())})
            assert again.status_code == 200, again.text
            assert again.json()["id"] == first.json()["id"]
