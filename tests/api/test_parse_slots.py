"""The API's parse slots: a tenant's share, the order of waiters, the bounded queue."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable

import pytest

from api.problems import Problem
from api.sandboxes import TenantParseSlots
from services.c3d.budget import ParseBudget

pytestmark = pytest.mark.timeout(30)

A, B, C = uuid.uuid4(), uuid.uuid4(), uuid.uuid4()


def _hold_in_thread(
    slots: TenantParseSlots, tenant: uuid.UUID, started: list[uuid.UUID], release: threading.Event
) -> threading.Thread:
    def run() -> None:
        with slots.hold(tenant, retry_after_s=1.0):
            started.append(tenant)
            release.wait(10)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _until(condition: Callable[[], bool]) -> None:
    deadline = time.monotonic() + 5
    while not condition():
        assert time.monotonic() < deadline, "condition never held"
        time.sleep(0.005)


def _waiting_for(slots: TenantParseSlots, tenant: uuid.UUID) -> Callable[[], bool]:
    return lambda: any(t == tenant for _, t in slots._waiting)


def test_a_tenant_at_its_share_waits_while_another_takes_the_free_slot() -> None:
    slots = TenantParseSlots(slots=2, tenant_slots=1, queue_per_tenant=5)
    started: list[uuid.UUID] = []
    release = threading.Event()
    first = _hold_in_thread(slots, A, started, release)
    _until(lambda: started == [A])
    second_a = _hold_in_thread(slots, A, started, release)
    _until(lambda: len(slots._waiting) == 1)  # A's second waits for A's first
    b = _hold_in_thread(slots, B, started, release)
    _until(lambda: started == [A, B])  # B overtakes A's waiting upload
    assert slots.held() == {A: 1, B: 1}
    release.set()
    for thread in (first, second_a, b):
        thread.join(5)
    assert started == [A, B, A]
    assert slots.held() == {}


def test_waiters_that_may_start_are_served_in_arrival_order() -> None:
    slots = TenantParseSlots(slots=1, tenant_slots=1, queue_per_tenant=5)
    started: list[uuid.UUID] = []
    gates = {t: threading.Event() for t in (A, B, C)}
    threads = [_hold_in_thread(slots, A, started, gates[A])]
    _until(lambda: started == [A])
    for tenant in (C, B):
        threads.append(_hold_in_thread(slots, tenant, started, gates[tenant]))
        _until(_waiting_for(slots, tenant))
    gates[A].set()
    _until(lambda: started == [A, C])
    gates[C].set()
    _until(lambda: started == [A, C, B])
    gates[B].set()
    for thread in threads:
        thread.join(5)


def test_past_its_queue_a_tenant_is_told_429_with_retry_after_and_others_are_not() -> None:
    slots = TenantParseSlots(slots=2, tenant_slots=1, queue_per_tenant=2)
    started: list[uuid.UUID] = []
    release = threading.Event()
    threads = [_hold_in_thread(slots, A, started, release) for _ in range(3)]  # 1 + 2 waiting
    _until(lambda: len(slots._waiting) == 2)
    with pytest.raises(Problem) as refused, slots.hold(A, retry_after_s=3.2):
        pass
    assert (refused.value.status, refused.value.code) == (429, "parse_queue_full")
    assert refused.value.headers == {"retry-after": "4"}
    with slots.hold(B, retry_after_s=1.0):  # B's share is untouched
        assert slots.held() == {A: 1, B: 1}
    release.set()
    for thread in threads:
        thread.join(5)


@pytest.mark.parametrize(
    ("size_bytes", "seconds"),
    [(0, 3.0), (2**20, 3.5), (690_176, 3.0 + 0.5 * 690_176 / 2**20), (200 * 2**20, 30.0)],
)
def test_the_budget_is_the_floor_plus_a_rate_per_mb_up_to_the_ceiling(
    size_bytes: int, seconds: float
) -> None:
    budget = ParseBudget(floor_s=3.0, s_per_mb=0.5, ceiling_s=30.0)
    assert budget.for_size(size_bytes) == pytest.approx(seconds)
