"""The API in process (FastAPI's TestClient) on a real, migrated PostgreSQL and Redis."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from api.app import create_app
from devstack.servers import start_postgres, start_redis
from services.db.migrate import upgrade
from services.settings import Settings


@contextmanager
def app_on_real_servers(base: Path, **settings: Any) -> Iterator[tuple[TestClient, str]]:
    """A client of the app built with ``settings`` on servers of its own; the database URL."""
    postgres = start_postgres(base)
    redis = start_redis(base)
    try:
        upgrade(postgres.url)
        configured = Settings(
            database_url=postgres.url, redis_url=redis.url, data_dir=base / "data", **settings
        )
        with TestClient(create_app(configured), raise_server_exceptions=False) as client:
            yield client, postgres.url
    finally:
        redis.stop()
        postgres.stop()
