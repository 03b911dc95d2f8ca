"""``/healthz``: the process answers. ``/readyz``: PostgreSQL and Redis answer too."""

from __future__ import annotations

import asyncio
import logging
from typing import Any, Final

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import text

from api.deps import AppServices, ServicesDep
from api.problems import MEDIA_TYPE, Problem

log = logging.getLogger("c3dsim.api.health")

router = APIRouter(tags=["health"])

_CHECK_TIMEOUT_S: Final = 2.0


@router.get("/healthz", summary="The process is up")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


def _ping_database(services: AppServices) -> None:
    with services.engine.connect() as connection:
        connection.execute(text("SELECT 1"))


async def _ping_redis(services: AppServices) -> None:
    await services.redis.ping()


async def _check(name: str, probe: Any) -> tuple[str, str | None]:
    try:
        await asyncio.wait_for(probe, _CHECK_TIMEOUT_S)
    except TimeoutError:
        return name, f"no answer within {_CHECK_TIMEOUT_S:g} s"
    except Exception as exc:
        # The reason for an operator; which server is down is what matters here.
        return name, type(exc).__name__
    return name, None


@router.get(
    "/readyz",
    summary="PostgreSQL and Redis are reachable",
    responses={503: {"description": "a dependency is down", "content": {MEDIA_TYPE: {}}}},
)
async def readyz(request: Request, services: ServicesDep) -> JSONResponse:
    results = await asyncio.gather(
        _check("postgres", run_in_threadpool(_ping_database, services)),
        _check("redis", _ping_redis(services)),
    )
    checks = {name: "ok" if failure is None else "down" for name, failure in results}
    down = [f"{name} ({failure})" for name, failure in results if failure is not None]
    if not down:
        return JSONResponse({"status": "ready", "checks": checks})
    log.warning("not ready", extra={"checks": checks, "failures": down})
    problem = Problem(
        503,
        "not_ready",
        "not ready: " + ", ".join(down) + " unreachable",
        extensions={"checks": checks},
    )
    return problem.response(request)
