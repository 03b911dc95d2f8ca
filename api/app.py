"""The FastAPI application: ``create_app(settings)`` builds it, ``api.main`` serves it."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib import metadata

import redis.asyncio
from fastapi import FastAPI

from api import (
    batches,
    comparisons,
    curves,
    erasure,
    health,
    metrics,
    openapi,
    problems,
    recordings,
    report,
    results,
    webhooks,
)
from api.completions import Completions
from api.deps import AppServices
from api.gate import RequestGate
from api.middleware import RequestContextMiddleware
from api.sandboxes import SandboxPool
from broker.queue import make_celery
from services.c3d.budget import ParseBudget
from services.db.async_pool import AsyncReadPool
from services.db.session import make_engine, make_session_factory
from services.settings import Settings, get_settings
from services.storage import make_blob_store

log = logging.getLogger("c3dsim.api")

# Health checks must answer quickly, also when a server is gone.
_REDIS_TIMEOUT_S = 1.0
_DB_CONNECT_TIMEOUT_S = 2
# Connections for the polls the event loop reads itself (one query each).
_ASYNC_READS = 4


def _version() -> str:
    try:
        return metadata.version("c3dsim")
    except metadata.PackageNotFoundError:
        return "0.0.0"


def _open_services(settings: Settings) -> AppServices:
    if settings.database_url is None or settings.redis_url is None:
        raise RuntimeError("the API needs DATABASE_URL and REDIS_URL (`make run` sets both)")
    engine = make_engine(
        settings.database_url,
        pool_size=10,
        max_overflow=10,
        pool_timeout=5,
        connect_args={"connect_timeout": _DB_CONNECT_TIMEOUT_S},
    )
    return AppServices(
        settings=settings,
        engine=engine,
        session_factory=make_session_factory(engine),
        blobs=make_blob_store(settings),
        sandboxes=SandboxPool(
            size=settings.parse_slots,
            budget=ParseBudget.from_settings(settings),
            tenant_slots=settings.tenant_parse_slots(),
            queue_per_tenant=settings.parse_queue_per_tenant,
        ),
        celery=make_celery(
            settings.redis_url,
            visibility_timeout_s=settings.visibility_timeout_s,
            task_time_limit_s=settings.task_time_limit_s,
            name="c3dsim-api",
        ),
        redis=redis.asyncio.Redis.from_url(
            settings.redis_url,
            socket_connect_timeout=_REDIS_TIMEOUT_S,
            socket_timeout=_REDIS_TIMEOUT_S,
        ),
        completions=Completions(settings.redis_url),
        reads=AsyncReadPool(
            settings.database_url, size=_ASYNC_READS, connect_timeout_s=_DB_CONNECT_TIMEOUT_S
        ),
    )


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        services = _open_services(settings)
        app.state.services = services
        services.completions.start()
        log.info("api started", extra={"data_dir": str(settings.data_dir.resolve())})
        try:
            yield
        finally:
            await services.completions.stop()
            await services.reads.close()
            services.sandboxes.close()
            services.celery.close()
            await services.redis.aclose()
            services.engine.dispose()
            log.info("api stopped")

    app = FastAPI(
        title="c3dsim",
        version=_version(),
        summary="How similar are two recorded 3D movements? C3D in, similarity indicators out.",
        lifespan=lifespan,
        # Served by api.openapi from this server's own files, not a CDN.
        docs_url=None,
        redoc_url=None,
    )
    app.include_router(recordings.router)
    app.include_router(comparisons.router)
    app.include_router(curves.router)
    app.include_router(report.router)
    app.include_router(results.router)
    app.include_router(batches.router)
    app.include_router(webhooks.router)
    app.include_router(erasure.router)
    app.include_router(health.router)
    problems.install(app)
    openapi.install(app, settings)
    http_metrics = metrics.install(app)
    # Inside the request context (its refusals carry a request id, are logged
    # and counted), outside everything that reads a body.
    app.add_middleware(RequestGate, settings=settings)
    # Last, so outermost: it counts the status the client got, a 500 included.
    app.add_middleware(RequestContextMiddleware, metrics=http_metrics)
    return app
