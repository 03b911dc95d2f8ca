"""Typed dependencies: what an endpoint may ask for, built once by the app's lifespan."""

from __future__ import annotations

import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Annotated

import redis.asyncio
from celery import Celery
from fastapi import Depends, Query, Request
from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from api.auth import require_tenant
from api.completions import Completions
from api.sandboxes import SandboxPool
from services.db.async_pool import AsyncReadPool
from services.settings import Settings
from services.storage import BlobStore


@dataclass(frozen=True, slots=True)
class AppServices:
    """Everything the lifespan opens and closes; one per API process."""

    settings: Settings
    engine: Engine
    session_factory: sessionmaker[Session]
    blobs: BlobStore
    sandboxes: SandboxPool
    celery: Celery
    redis: redis.asyncio.Redis
    completions: Completions
    # The requests that are one statement (asking for a comparison, a poll),
    # sent from the event loop itself in autocommit (no thread, no ORM, no
    # BEGIN and COMMIT round trips): see there.
    reads: AsyncReadPool


# The two below are ``async`` only so that FastAPI calls them in the event loop:
# a plain ``def`` dependency is run in its thread pool, a hand-off that cost
# more per request than all they do.
async def get_services(request: Request) -> AppServices:
    return services_of(request)


def services_of(request: Request) -> AppServices:
    """The services of the request's app (what ``ServicesDep`` gives, without FastAPI)."""
    services: AppServices = request.app.state.services
    return services


ServicesDep = Annotated[AppServices, Depends(get_services)]


async def get_settings(services: ServicesDep) -> Settings:
    return services.settings


def get_session(services: ServicesDep) -> Iterator[Session]:
    """A session for the request; the endpoint commits what it writes (repositories never do)."""
    with services.session_factory() as session:
        yield session


# Text a query may filter on: PostgreSQL text holds no NUL, so a NUL is refused (422).
StoredText = Annotated[str, Query(pattern="^[^\x00]*$", max_length=200)]

SettingsDep = Annotated[Settings, Depends(get_settings)]
SessionDep = Annotated[Session, Depends(get_session)]
# The tenant of the request's API key (401 without a valid one): see api.auth.
TenantDep = Annotated[uuid.UUID, Depends(require_tenant)]
