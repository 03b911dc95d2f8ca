"""docker-compose.yml cannot run here (no Docker engine): keep it consistent with the code."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any

import pytest
import yaml

from services.settings import Settings
from tests.conftest import REPO


@pytest.fixture(scope="module")
def compose() -> dict[str, Any]:
    document: dict[str, Any] = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    return document


def _module_file(spec: str) -> Path:
    module = spec.split(":")[0]
    return REPO / (module.replace(".", "/") + ".py")


def test_it_runs_the_api_a_worker_postgres_redis_and_a_migration_step(compose: dict) -> None:
    assert set(compose["services"]) == {"api", "worker", "postgres", "redis", "migrate"}
    assert compose["services"]["postgres"]["image"].startswith("postgres:")
    assert compose["services"]["redis"]["image"].startswith("redis:")


def test_redis_keeps_an_append_only_file_on_a_volume(compose: dict) -> None:
    redis = compose["services"]["redis"]
    command = redis["command"]
    assert command[command.index("--appendonly") + 1] == "yes"
    assert any(v.endswith(":/data") for v in redis["volumes"])


def test_every_long_running_service_has_a_healthcheck_and_waits_for_its_dependencies(
    compose: dict,
) -> None:
    services = compose["services"]
    for name in ("postgres", "redis", "api", "worker"):
        assert "healthcheck" in services[name], name
    for name in ("api", "worker"):
        depends = services[name]["depends_on"]
        assert depends["migrate"]["condition"] == "service_completed_successfully"
        assert depends["redis"]["condition"] == "service_healthy"
    assert services["migrate"]["depends_on"]["postgres"]["condition"] == "service_healthy"


def test_commands_name_modules_that_exist(compose: dict) -> None:
    services = compose["services"]
    api = services["api"]["command"]
    assert api[0] == "uvicorn" and _module_file(api[1]).is_file()
    worker = services["worker"]["command"]
    assert worker[:2] == ["celery", "-A"] and _module_file(worker[2]).is_file()
    assert services["migrate"]["command"] == ["alembic", "upgrade", "head"]
    assert (REPO / "alembic.ini").is_file() and (REPO / "migrations" / "env.py").is_file()


def test_api_and_worker_share_the_blob_volume_and_valid_settings(compose: dict) -> None:
    services = compose["services"]
    env = services["api"]["environment"]
    assert env == services["worker"]["environment"] == services["migrate"]["environment"]
    assert env["DATABASE_URL"].split("@")[1].startswith("postgres:5432/")
    assert env["REDIS_URL"].startswith("redis://redis:6379")
    # The same validation the processes apply at start (visibility > task limit...).
    settings = Settings.model_validate(env)
    assert str(settings.data_dir) == "/data"
    for name in ("api", "worker"):
        assert f"blobs:{settings.data_dir}" in services[name]["volumes"]
    assert "blobs" in compose["volumes"]


def test_dockerfile_copies_what_the_commands_need() -> None:
    sources = {
        source
        for line in (REPO / "Dockerfile").read_text().splitlines()
        if line.startswith("COPY ")
        for source in shlex.split(line)[1:-1]
    }
    needed = {"requirements.lock", "pyproject.toml", "alembic.ini"}
    needed |= {"services", "api", "worker", "migrations"}
    assert needed <= sources
