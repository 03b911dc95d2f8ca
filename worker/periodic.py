"""Periodic jobs in the worker's main process: the sweeper, and whatever else registers.

``register(name, interval_s, fn)`` adds a job; a daemon thread started on
``worker_ready`` (the main process only, after the pool has forked) runs each
one every ``interval_s``. With several workers every one runs the thread, and
a PostgreSQL advisory lock per job (``pg_try_advisory_lock``, on a connection
of its own, released with it if the process dies) lets one of them act at a
time; the others skip that round.

Why a thread and not Celery beat: beat publishes its ticks through Redis, so
the sweeper would stop exactly when Redis is the problem it is there to
recover from; beat embedded with ``-B`` must run in only one worker; and a
beat task runs in a pool child under the task time limit, next to the jobs it
is meant to watch. The thread needs no extra process and survives a Redis
outage (its publishes fail and are retried by the next sweep).
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

from celery import Celery
from celery.signals import worker_ready, worker_shutdown
from sqlalchemy import Engine, func, select
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session, sessionmaker

from broker.queue import make_celery, publish_comparison
from services.db.session import make_engine, make_session_factory
from services.erasure import collect_orphans
from services.idempotency import purge_expired
from services.settings import Settings
from services.storage.factory import make_blob_store
from services.sweeper import SweepLimits, sweep_comparisons
from worker.app import settings

log = logging.getLogger("c3dsim.worker.periodic")

# A task cannot run past the hard limit; a little more than that, and the
# worker that ran it is certainly gone (the pool's timer kills at the limit).
RUNNING_GRACE_S: Final = 10.0
_MAX_IDLE_S: Final = 1.0
_PURGE_INTERVAL_S: Final = 600.0
_ORPHANS_INTERVAL_S: Final = 3600.0  # blobs an upload or a deletion left behind


@dataclass(frozen=True, slots=True)
class PeriodicServices:
    """What a periodic job receives: the main process's own connections."""

    settings: Settings
    engine: Engine
    session_factory: sessionmaker[Session]
    celery: Celery  # a client, for publishing tasks by name


Job = Callable[[PeriodicServices], None]


@dataclass(slots=True)
class _Registered:
    name: str
    interval_s: float
    fn: Job
    lock_key: int
    due: float = 0.0


_jobs: dict[str, _Registered] = {}
_stop = threading.Event()
_thread: threading.Thread | None = None
_services: PeriodicServices | None = None


def register(name: str, interval_s: float, fn: Job) -> None:
    """Run ``fn(services)`` every ``interval_s`` seconds in one worker at a time.

    ``fn`` owns its transactions. An exception is logged and the job runs
    again at its next interval. Register at import time of a module the worker
    includes (``celery_app.conf.include``).
    """
    if interval_s <= 0:
        raise ValueError(f"interval_s must be positive, not {interval_s}")
    _jobs[name] = _Registered(name, interval_s, fn, _lock_key(name))


def _lock_key(name: str) -> int:
    digest = hashlib.sha256(f"c3dsim.periodic:{name}".encode()).digest()
    return int.from_bytes(digest[:8], "big", signed=True)


def _run_locked(services: PeriodicServices, job: _Registered) -> None:
    connection = services.engine.connect().execution_options(isolation_level="AUTOCOMMIT")
    try:
        if not connection.scalar(select(func.pg_try_advisory_lock(job.lock_key))):
            return  # another worker's thread is on it
        try:
            job.fn(services)
        finally:
            connection.scalar(select(func.pg_advisory_unlock(job.lock_key)))
    finally:
        connection.close()


def _loop(services: PeriodicServices) -> None:
    while not _stop.is_set():
        now = time.monotonic()
        for job in list(_jobs.values()):
            if job.due > now:
                continue
            job.due = now + job.interval_s
            try:
                _run_locked(services, job)
            except DBAPIError as exc:
                # PostgreSQL down or restarting: the operator's news, no traceback.
                log.warning(
                    "periodic job %s: database unavailable: %s", job.name, type(exc).__name__
                )
            except Exception:
                log.exception("periodic job %s failed", job.name)
        next_due = min((job.due for job in _jobs.values()), default=now + _MAX_IDLE_S)
        _stop.wait(min(max(next_due - time.monotonic(), 0.0), _MAX_IDLE_S))


def _open(settings: Settings) -> PeriodicServices:
    assert settings.database_url is not None and settings.redis_url is not None
    engine = make_engine(settings.database_url, pool_size=2, max_overflow=0)
    return PeriodicServices(
        settings=settings,
        engine=engine,
        session_factory=make_session_factory(engine),
        celery=make_celery(
            settings.redis_url,
            visibility_timeout_s=settings.visibility_timeout_s,
            task_time_limit_s=settings.task_time_limit_s,
            name="c3dsim-periodic",
        ),
    )


def _forget_in_child() -> None:
    # A pool child forked later (a replacement) inherits the engine's sockets:
    # drop them without closing, they are the main process's.
    if _services is not None:
        _services.engine.dispose(close=False)


def _start(**_: Any) -> None:
    global _thread, _services
    if _thread is not None:
        return
    _services = _open(settings)
    _stop.clear()
    _thread = threading.Thread(target=_loop, args=(_services,), name="c3dsim-periodic", daemon=True)
    _thread.start()
    log.info("periodic jobs started", extra={"jobs": sorted(_jobs)})


def _purge_idempotency_keys(services: PeriodicServices) -> None:
    purge_expired(session_factory=services.session_factory)


def _collect_orphan_blobs(services: PeriodicServices) -> None:
    blobs = make_blob_store(services.settings)
    with services.session_factory() as session:
        gone = collect_orphans(blobs, session)
    if gone:
        log.info("orphan blobs collected", extra={"count": len(gone)})


def _shutdown(**_: Any) -> None:
    global _thread
    _stop.set()
    if _thread is not None:
        _thread.join(timeout=5.0)
        _thread = None
    if _services is not None:
        _services.engine.dispose()
        _services.celery.close()


def sweep(services: PeriodicServices) -> None:
    """The sweeper's round (``services.sweeper``), with the limits from the settings."""
    limits = SweepLimits(
        stuck_after_s=services.settings.stuck_queued_after_s,
        running_deadline_s=services.settings.longest_run_s + RUNNING_GRACE_S,
        max_attempts=services.settings.max_attempts,
    )
    sweep_comparisons(
        session_factory=services.session_factory,
        publish=lambda comparison_id: publish_comparison(services.celery, comparison_id),
        limits=limits,
    )


register("comparisons.sweep", settings.sweep_interval_s, sweep)
register("idempotency.purge", _PURGE_INTERVAL_S, _purge_idempotency_keys)
register("blobs.collect_orphans", _ORPHANS_INTERVAL_S, _collect_orphan_blobs)
os.register_at_fork(after_in_child=_forget_in_child)
worker_ready.connect(_start)
worker_shutdown.connect(_shutdown)
