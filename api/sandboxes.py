"""The API's C3D reader sandboxes, shared fairly between tenants.

A ``ReaderSandbox`` parses one file at a time, so the API keeps a pool of
``parse_slots`` of them (each a long-lived child process, started on its
first read). Three rules keep one tenant from stalling the others:

- a file may take only the time its size justifies (``ParseBudget``), the
  fallback reader's retry included, so a hostile 0.7 MB file holds a slot
  for about 3 s, not 30 s plus a retry;
- a tenant holds at most ``tenant_slots`` sandboxes at once: its further
  uploads wait for one of its own to finish, while other tenants' uploads
  take the free ones;
- at most ``queue_per_tenant`` of a tenant's uploads wait; one more is told
  429 with a Retry-After, so a flood of uploads cannot take every worker
  thread of the API while it waits.

Waiting uploads that may start are served in arrival order.
"""

from __future__ import annotations

import math
import os
import threading
import uuid
from collections import Counter, deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from api.problems import Problem
from services.c3d import ReaderSandbox, Recording
from services.c3d.budget import ParseBudget
from services.c3d.sandbox import FALLBACK_TARGET


class TenantParseSlots:
    """A counting semaphore of ``slots`` with a per-tenant share and a per-tenant queue."""

    def __init__(self, *, slots: int, tenant_slots: int, queue_per_tenant: int) -> None:
        if slots < 1 or tenant_slots < 1 or queue_per_tenant < 0:
            raise ValueError("parse slots must be positive")
        self.slots = slots
        self.tenant_slots = min(tenant_slots, slots)
        self.queue_per_tenant = queue_per_tenant
        self._cond = threading.Condition()
        self._held: Counter[uuid.UUID] = Counter()
        self._waiting: deque[tuple[object, uuid.UUID]] = deque()

    def _may_start(self, ticket: object, tenant: uuid.UUID) -> bool:
        if sum(self._held.values()) >= self.slots:
            return False
        for earlier, other in self._waiting:
            if earlier is ticket:
                return self._held[tenant] < self.tenant_slots
            if self._held[other] < self.tenant_slots:
                return False  # an earlier upload that may start goes first
        return False

    @contextmanager
    def hold(self, tenant: uuid.UUID, *, retry_after_s: float) -> Iterator[None]:
        """One slot for ``tenant`` until the block ends; 429 when its queue is full."""
        ticket = object()
        with self._cond:
            waiting = sum(1 for _, other in self._waiting if other == tenant)
            busy = self._held[tenant] >= self.tenant_slots or sum(self._held.values()) >= self.slots
            if busy and waiting >= self.queue_per_tenant:
                raise Problem(
                    429,
                    "parse_queue_full",
                    f"{self._held[tenant]} of your uploads are being read and {waiting} are "
                    "waiting; send more when they are done",
                    title="Too many uploads at once",
                    headers={"retry-after": str(max(1, math.ceil(retry_after_s)))},
                )
            self._waiting.append((ticket, tenant))
            try:
                self._cond.wait_for(lambda: self._may_start(ticket, tenant))
            finally:
                self._waiting.remove((ticket, tenant))
            self._held[tenant] += 1
            # Whoever is next in line may be able to start now that the queue moved.
            self._cond.notify_all()
        try:
            yield
        finally:
            with self._cond:
                self._held[tenant] -= 1
                if not self._held[tenant]:
                    del self._held[tenant]
                self._cond.notify_all()

    def held(self) -> dict[uuid.UUID, int]:
        with self._cond:
            return dict(self._held)


@dataclass(frozen=True, slots=True)
class TenantReader:
    """A ``RecordingReader`` for one tenant's uploads (what ``store_upload`` calls)."""

    pool: SandboxPool
    tenant_id: uuid.UUID

    def read(self, path: str | os.PathLike[str]) -> Recording:
        return self.pool.read(path, tenant_id=self.tenant_id)


class SandboxPool:
    def __init__(
        self,
        *,
        size: int,
        budget: ParseBudget,
        tenant_slots: int | None = None,
        queue_per_tenant: int = 8,
    ) -> None:
        if size < 1:
            raise ValueError("a sandbox pool needs at least one sandbox")
        self.budget = budget
        self._all = [
            ReaderSandbox(timeout_s=budget.ceiling_s, on_timeout=FALLBACK_TARGET)
            for _ in range(size)
        ]
        self._free = list(self._all)
        self._free_lock = threading.Lock()
        self._slots = TenantParseSlots(
            slots=size,
            tenant_slots=tenant_slots or size,
            queue_per_tenant=queue_per_tenant,
        )
        self._closed = threading.Event()

    @contextmanager
    def lease(self, tenant_id: uuid.UUID) -> Iterator[ReaderSandbox]:
        """A sandbox for this thread alone until the block ends, within the tenant's share."""
        if self._closed.is_set():
            raise RuntimeError("the sandbox pool is closed")
        with self._slots.hold(tenant_id, retry_after_s=self.budget.floor_s):
            # A held slot guarantees a free sandbox: there are as many of each.
            with self._free_lock:
                sandbox = self._free.pop()
            try:
                yield sandbox
            finally:
                with self._free_lock:
                    self._free.append(sandbox)

    def read(self, path: str | os.PathLike[str], *, tenant_id: uuid.UUID) -> Recording:
        """Parse ``path`` for ``tenant_id`` within the time its size allows."""
        timeout_s = self.budget.for_size(os.path.getsize(path))
        with self.lease(tenant_id) as sandbox:
            return sandbox.read(path, timeout_s=timeout_s)

    def for_tenant(self, tenant_id: uuid.UUID) -> TenantReader:
        return TenantReader(self, tenant_id)

    def held(self) -> dict[uuid.UUID, int]:
        """Slots held now, per tenant (for tests and metrics)."""
        return self._slots.held()

    def close(self) -> None:
        self._closed.set()
        for sandbox in self._all:
            sandbox.close()
