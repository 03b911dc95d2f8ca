"""Batch items on the ``batch`` queue: ``c3dsim.run_batch_item(item_id)``, and the batch sweep.

The worker consumes ``interactive`` before ``batch`` (``queue_order_strategy``
"priority" in ``broker.queue``, ``--queues interactive,batch``), one message
per free process (prefetch 1): a batch of thousands waits behind every
interactive comparison, and an interactive one waits at most for the batch
items already running to end.
"""

from __future__ import annotations

import logging
import multiprocessing
import time
import uuid
from collections.abc import Sequence

import redis

from broker.queue import BATCH_QUEUE, RUN_BATCH_ITEM_TASK, publish_batch_items
from services.batches import BatchItemNotFound, BatchSweepLimits, run_batch_item, sweep_batches
from services.c3d import ReaderSandbox
from services.c3d.sandbox import FALLBACK_TARGET
from services.logs import log_context
from worker.app import celery_app, settings, worker_services
from worker.periodic import RUNNING_GRACE_S, PeriodicServices, register
from worker.webhooks import publish_deliveries

log = logging.getLogger("c3dsim.worker.batches")

_sandbox: ReaderSandbox | None = None
_redis: redis.Redis | None = None  # the main process's, for the sweep's look at the queue


def _reader() -> ReaderSandbox:
    # Made on the first reparse item only: a child that never parses never
    # starts the reader's fork server. Reused for the child's life, as the API does.
    global _sandbox
    if _sandbox is None:
        _let_multiprocessing_start_children()
        _sandbox = ReaderSandbox(timeout_s=settings.parse_timeout_s, on_timeout=FALLBACK_TARGET)
    return _sandbox


def _let_multiprocessing_start_children() -> None:
    """Let the sandbox start its reader children from a Celery pool child.

    billiard makes its pool child multiprocessing's current process, daemonic
    and with billiard's own authkey type; multiprocessing then refuses to
    start a child (daemonic processes may not have children) or to pickle
    the authkey for its fork server. The reader children are daemonic
    themselves and go with this process (the fork server exits when this end
    of its pipe closes), which is what the flag is there to ensure.
    """
    current = multiprocessing.current_process()
    current.daemon = False
    authkey = bytes(current.authkey)
    current._config["authkey"] = multiprocessing.process.AuthenticationString(authkey)  # type: ignore[attr-defined]


def _run(item_id: str) -> str:
    """Idempotent: the item's state is checked first, and each step is guarded by it."""
    with log_context(request_id=f"batch-item:{item_id}"):
        try:
            parsed = uuid.UUID(item_id)
        except ValueError:
            log.error("task message with an invalid batch item id")
            return "rejected"
        services = worker_services()
        began = time.perf_counter()
        try:
            outcome = run_batch_item(
                session_factory=services.session_factory,
                # The comparison's own writes, like an interactive run's: asynchronous
                # commits (recomputable), the claim and success on autocommit connections.
                run_sessions=services.run_sessions,
                single_statements=services.run_single_statements,
                recordings=services.recordings,
                blobs=services.blobs,
                reader=_reader,
                item_id=parsed,
                public_url=settings.public_url,
                running_stale_after_s=settings.task_time_limit_s,
            )
        except BatchItemNotFound:
            log.error("task message for a batch item that does not exist")
            return "rejected"
        if outcome.added:
            try:
                publish_batch_items(celery_app, outcome.added)
            except Exception as exc:
                # The items are committed rows: the batch sweep publishes them.
                log.warning("could not publish batch items: %s", type(exc).__name__)
        if outcome.deliveries:
            try:
                publish_deliveries()
            except Exception as exc:
                # A hint only: the deliveries are rows, the periodic scan sends them.
                log.warning("could not publish webhook deliveries: %s", type(exc).__name__)
        duration_ms = round((time.perf_counter() - began) * 1000.0, 2)
        log.debug(
            "batch item finished", extra={"status": outcome.status, "duration_ms": duration_ms}
        )
        return outcome.status


def _batch_queue_is_empty(services: PeriodicServices) -> bool:
    global _redis
    try:
        if _redis is None:
            assert services.settings.redis_url is not None
            _redis = redis.Redis.from_url(
                services.settings.redis_url, socket_connect_timeout=1.0, socket_timeout=1.0
            )
        # kombu's Redis transport keeps a queue as a list under its name (a
        # message without a priority, as every one here, goes to that list).
        return int(_redis.llen(BATCH_QUEUE)) == 0
    except Exception as exc:
        # Redis unreachable: nothing could be published anyway; try next round.
        log.warning("could not read the batch queue's length: %s", type(exc).__name__)
        return False


def sweep(services: PeriodicServices) -> None:
    """The batch sweep (``services.batches.sweep_batches``) with the settings' limits."""

    def publish(item_ids: Sequence[uuid.UUID]) -> None:
        publish_batch_items(services.celery, item_ids)

    swept = sweep_batches(
        session_factory=services.session_factory,
        publish=publish,
        queue_is_empty=lambda: _batch_queue_is_empty(services),
        limits=BatchSweepLimits(
            stuck_after_s=services.settings.stuck_queued_after_s,
            running_deadline_s=services.settings.task_time_limit_s + RUNNING_GRACE_S,
            max_attempts=services.settings.max_attempts,
        ),
        public_url=services.settings.public_url,
    )
    if swept.deliveries:
        publish_deliveries()


# Registered by call, not as a decorator: Celery's decorator is untyped.
run_batch_item_task = celery_app.task(name=RUN_BATCH_ITEM_TASK)(_run)
register("batches.sweep", settings.sweep_interval_s, sweep)
