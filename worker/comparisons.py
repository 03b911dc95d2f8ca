"""The task that computes one comparison: ``c3dsim.run_comparison(comparison_id)``.

``run_one`` is its body, which the drain (``worker.drain``) runs for each id it pops
(without the announcement, which the drain's next step in Redis makes).
"""

from __future__ import annotations

import logging
import time
import uuid

from broker.queue import RUN_COMPARISON_TASK, announce_finished
from services.comparisons import run_comparison
from services.errors import ComparisonNotFound
from services.logs import log_context
from worker.app import WorkerServices, celery_app, settings, worker_services
from worker.webhooks import publish_deliveries

log = logging.getLogger("c3dsim.worker.comparisons")


def _run(comparison_id: str) -> str:
    with log_context(comparison_id=comparison_id):
        try:
            parsed = uuid.UUID(comparison_id)
        except ValueError:
            # Retrying cannot fix a malformed message.
            log.error("task message with an invalid comparison id")
            return "rejected"
        return run_one(parsed, announce=True)


def run_one(comparison_id: uuid.UUID, *, announce: bool) -> str:
    """Run the comparison, announce it, send its webhooks; its final status.

    ``announce=False`` leaves the announcement to the caller, once this
    returns or raises: a drain makes it in the script call that pops its next
    id, one round trip to Redis instead of two (``broker.drain``).

    Idempotent: ``run_comparison`` claims the row first and upserts its result.
    Raises what ``run_comparison`` raises (the comparison already recorded
    ``failed`` if it was its fault), the soft time limit included.
    """
    with log_context(comparison_id=str(comparison_id)):
        services = worker_services()
        began = time.perf_counter()
        try:
            outcome = run_comparison(
                # The run's own writes: asynchronous commit (WorkerServices.run_engine).
                session_factory=services.run_sessions,
                single_statements=services.run_single_statements,
                recordings=services.recordings,
                blobs=services.blobs,
                comparison_id=comparison_id,
                public_url=settings.public_url,
                # A drain's comparison may run up to this long (its limits are longer).
                running_stale_after_s=settings.longest_run_s,
            )
        except ComparisonNotFound:
            log.error("task message for a comparison that does not exist")
            return "rejected"
        finally:
            if announce:
                _announce(services, comparison_id)
        status = outcome.status
        # Only when this run enqueued some: a task per comparison otherwise
        # doubles the worker's load. Deliveries enqueued by a run that raised
        # are sent by the periodic scan.
        if outcome.deliveries:
            _publish_deliveries()
        duration_ms = round((time.perf_counter() - began) * 1000.0, 2)
        log.info("comparison finished", extra={"status": status, "duration_ms": duration_ms})
        return status


def _announce(services: WorkerServices, comparison_id: uuid.UUID) -> None:
    try:
        announce_finished(services.redis, comparison_id)
    except Exception as exc:
        # Only a wake-up call: waiting requests re-read the row on their own.
        log.warning("could not announce a finished comparison: %s", type(exc).__name__)


def _publish_deliveries() -> None:
    try:
        publish_deliveries()
    except Exception as exc:
        # Only a hint: the deliveries are committed rows, the periodic scan sends them.
        log.warning("could not publish webhook deliveries: %s", type(exc).__name__)


# Registered by call, not as a decorator: Celery's decorator is untyped.
run_comparison_task = celery_app.task(name=RUN_COMPARISON_TASK)(_run)
