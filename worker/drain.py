"""The drain: ``c3dsim.drain_interactive(token)`` runs queued interactive comparisons.

The protocol (the slot it holds, when it is published, why there is no race)
and its loop (``drain``) are ``broker.drain``'s; here the loop is given the
per-id task's body and the settings. The loop: pop an id, run it exactly as
``c3dsim.run_comparison`` would (``worker.comparisons.run_one``), again,
until the list is empty (the slot is then released in the same step), or
until it ran its share, when it hands on to a continuation and returns so that
the child can take a batch item in between. Each comparison is announced to
``Prefer: wait`` requests by the step after it (the pop, the release or the
hand-on: one round trip), not by ``run_one``.

Time limits, per comparison: the drain starts comparisons only during its
first ``drain_max_s``, and its limits are the task's plus that much, so each
comparison in it has at least the task's soft and hard limits. A soft limit
fails the comparison that overran (``run_comparison`` records it, as in the
per-id task); the drain then hands the rest on to a fresh task, with fresh
limits, and returns. A hard kill leaves that comparison ``running`` and the
slot held until it expires: the sweeper's (``broker.drain`` says how).
"""

from __future__ import annotations

import functools

from broker.drain import DrainSlot, drain
from broker.queue import DRAIN_TASK, soft_time_limit
from worker.app import celery_app, settings, worker_services
from worker.comparisons import run_one


def _drain(token: str) -> str:
    slot = DrainSlot(worker_services().redis, token, slot_ttl_s=settings.drain_slot_ttl_s)
    return drain(
        slot,
        functools.partial(run_one, announce=False),
        max_comparisons=settings.drain_max_comparisons,
        max_s=settings.drain_max_s,
    )


# Registered by call, not as a decorator: Celery's decorator is untyped.
drain_task = celery_app.task(
    name=DRAIN_TASK,
    time_limit=settings.task_time_limit_s + settings.drain_max_s,
    soft_time_limit=soft_time_limit(settings.task_time_limit_s) + settings.drain_max_s,
)(_drain)
