"""The Celery worker: ``celery -A worker.app:celery_app worker -Q interactive --pool prefork``.

Each pool child opens its own engine and blob store after the fork
(``worker_process_init``): a connection pool inherited across fork would
share sockets between processes. Results are written to PostgreSQL, so the
app has no result backend.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import redis
from celery.signals import setup_logging, worker_process_init, worker_process_shutdown
from sqlalchemy import Connection, Engine
from sqlalchemy.orm import Session, sessionmaker

from broker.queue import make_celery
from services.db.session import make_autocommit_connections, make_engine, make_session_factory
from services.logs import configure_logging
from services.recording_cache import RecordingCache
from services.settings import Settings, get_settings
from services.storage import BlobStore, make_blob_store

log = logging.getLogger("c3dsim.worker")

settings: Settings = get_settings()
if settings.redis_url is None or settings.database_url is None:
    raise RuntimeError("the worker needs DATABASE_URL and REDIS_URL (`make run` sets both)")

celery_app = make_celery(
    settings.redis_url,
    visibility_timeout_s=settings.visibility_timeout_s,
    task_time_limit_s=settings.task_time_limit_s,
    name="c3dsim-worker",
)
celery_app.conf.update(
    worker_concurrency=settings.worker_concurrency,
    # A child opens its services before it says it is up (_init_child: the
    # compiled kernel, spm1d's matplotlib import): seconds of CPU, more on a
    # busy machine than Celery's default wait of 4 s. A child replacing one
    # killed at the hard time limit was then killed in turn, again and again.
    worker_proc_alive_timeout=60.0,
    include=[
        "worker.comparisons",
        "worker.drain",
        "worker.webhooks",
        "worker.periodic",
        "worker.batches",
    ],
)


@dataclass(frozen=True, slots=True)
class WorkerServices:
    engine: Engine
    session_factory: sessionmaker[Session]
    # A comparison run's own writes only (worker.comparisons.run_one, and a batch
    # item's comparison): on their own engine, asynchronous commit unless
    # C3DSIM_RUN_ASYNCHRONOUS_COMMIT is off (services.comparison_runs says why they
    # may be). Everything else (batch bookkeeping, webhook deliveries) commits on the
    # engine above, synchronously.
    run_engine: Engine
    run_sessions: sessionmaker[Session]
    run_single_statements: Callable[[], Connection]  # autocommit connections
    blobs: BlobStore
    recordings: RecordingCache  # the arrays this child read lately, for its next runs
    redis: redis.Redis  # for announcing finished comparisons


_services: WorkerServices | None = None


def _open() -> WorkerServices:
    # The compiled indicators kernel, loaded before the first task and chosen for
    # this process (until then the kernel runs on numpy: the same bits, 14x the
    # time). Here, not only in _init_child: a non-forking pool never sends
    # worker_process_init.
    from services.analysis import spm
    from services.indicators import warm_up

    warm_up()
    # spm1d imports matplotlib (~1.3-2.5 s of CPU): paid here, once per process, not
    # in the first comparison that asks for spm.
    log.info("spm1d warmed up", extra={"spm_warm_up_s": round(spm.warm_up(), 3)})
    return open_services(settings)


def open_services(settings: Settings) -> WorkerServices:
    """The engines, blob store, recording cache and Redis client of a worker process.

    Connections are opened on first use: a child that only runs comparisons
    holds one, on the run engine.
    """
    assert settings.database_url is not None and settings.redis_url is not None
    # A child runs one task at a time: one connection, and one spare.
    engine = make_engine(settings.database_url, pool_size=1, max_overflow=1)
    run_engine = (
        make_engine(settings.database_url, asynchronous_commit=True, pool_size=1, max_overflow=1)
        if settings.run_asynchronous_commit
        else engine
    )
    return WorkerServices(
        engine=engine,
        session_factory=make_session_factory(engine),
        run_engine=run_engine,
        run_sessions=make_session_factory(run_engine),
        run_single_statements=make_autocommit_connections(run_engine),
        blobs=make_blob_store(settings),
        recordings=RecordingCache(),
        redis=redis.Redis.from_url(
            settings.redis_url, socket_connect_timeout=1.0, socket_timeout=1.0
        ),
    )


def worker_services() -> WorkerServices:
    """This process's engine and blob store (opened on first use under a non-forking pool)."""
    global _services
    if _services is None:
        _services = _open()
    return _services


def _configure_logging(**_: Any) -> None:
    # Connected, so Celery leaves logging alone: JSON lines like the API's.
    configure_logging(settings.log_level)
    # One line per task is ours ("comparison finished", with the comparison id
    # and the duration); Celery's received/succeeded lines would repeat it.
    # Its failures are logged at ERROR and still show.
    for name in ("celery.worker.strategy", "celery.app.trace"):
        logging.getLogger(name).setLevel(logging.WARNING)


def _init_child(**_: Any) -> None:
    global _services
    _services = _open()
    log.info("worker child ready")


def _shutdown_child(**_: Any) -> None:
    if _services is not None:
        _services.engine.dispose()
        _services.run_engine.dispose()
        _services.redis.close()


# Connected by call, not decorator: Celery's signals are untyped.
setup_logging.connect(_configure_logging)
worker_process_init.connect(_init_child)
worker_process_shutdown.connect(_shutdown_child)
