"""The drain: ``c3dsim.drain_interactive(token)`` runs queued interactive comparisons.

The protocol (the slot it holds, when it is published, why there is no race)
is ``broker.drain``'s. Here: pop an id, run it exactly as
``c3dsim.run_comparison`` would (``worker.comparisons.run_one``), again,
until the list is empty (the slot is then released in the same step), or
until it ran its share, when it hands on to a continuation and returns so that
the child can take a batch item in between.

Time limits, per comparison: the drain starts comparisons only during its
first ``drain_max_s``, and its limits are the task's plus that much, so each
comparison in it has at least the task's soft and hard limits. A soft limit
fails the comparison that overran (``run_comparison`` records it, as in the
per-id task); the drain then hands the rest on to a fresh task, with fresh
limits, and returns. A hard kill leaves that comparison ``running`` and the
slot held until it expires: the sweeper's (``broker.drain`` says how).
"""

from __future__ import annotations

import logging
import time
import uuid

from celery.exceptions import SoftTimeLimitExceeded

from broker.drain import DrainSlot
from broker.queue import DRAIN_TASK, soft_time_limit
from worker.app import celery_app, settings, worker_services
from worker.comparisons import run_one

log = logging.getLogger("c3dsim.worker.drain")


def _drain(token: str) -> str:
    slot = DrainSlot(worker_services().redis, token, slot_ttl_s=settings.drain_slot_ttl_s)
    began = time.monotonic()
    ran = 0
    outcome = "drained"
    while True:
        if (
            ran >= settings.drain_max_comparisons
            or time.monotonic() - began >= settings.drain_max_s
        ):
            outcome = f"handed on to {slot.hand_on()}"
            break
        pending = slot.next()
        if pending is None:
            break
        ran += 1
        try:
            comparison_id = uuid.UUID(pending)
        except ValueError:
            log.error("a pending id that is not a comparison id", extra={"pending": pending})
            continue
        try:
            run_one(comparison_id)
        except SoftTimeLimitExceeded:
            # This comparison is failed already; the hard limit is seconds away.
            outcome = f"time limit; handed on to {slot.hand_on()}"
            break
        except Exception:
            # As the per-id task: the comparison recorded its own failure, or
            # (the database down) stays queued or running for the sweeper.
            # The next one may well run.
            log.exception("a comparison raised in a drain", extra={"comparison_id": pending})
    log.info("drain ended", extra={"ran": ran, "outcome": outcome})
    return outcome


# Registered by call, not as a decorator: Celery's decorator is untyped.
drain_task = celery_app.task(
    name=DRAIN_TASK,
    time_limit=settings.task_time_limit_s + settings.drain_max_s,
    soft_time_limit=soft_time_limit(settings.task_time_limit_s) + settings.drain_max_s,
)(_drain)
