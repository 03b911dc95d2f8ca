"""docker-compose.yml cannot run here (no Docker engine): keep it consistent with the code."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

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


def test_it_runs_the_api_a_worker_postgres_redis_minio_and_one_shot_steps(compose: dict) -> None:
    services = compose["services"]
    assert set(services) == {
        "api", "worker", "postgres", "redis", "minio", "createbucket", "migrate",
    }  # fmt: skip
    assert services["postgres"]["image"].startswith("postgres:")
    assert services["redis"]["image"].startswith("redis:")
    # Pinned releases: "latest" of MinIO changes under a deployment.
    assert services["minio"]["image"].startswith("minio/minio:RELEASE.")
    assert services["createbucket"]["image"].startswith("minio/mc:RELEASE.")


def test_redis_keeps_an_append_only_file_on_a_volume(compose: dict) -> None:
    redis = compose["services"]["redis"]
    command = redis["command"]
    assert command[command.index("--appendonly") + 1] == "yes"
    assert any(v.endswith(":/data") for v in redis["volumes"])


def test_every_long_running_service_has_a_healthcheck_and_waits_for_its_dependencies(
    compose: dict,
) -> None:
    services = compose["services"]
    for name in ("postgres", "redis", "minio", "api", "worker"):
        assert "healthcheck" in services[name], name
    for name in ("api", "worker"):
        depends = services[name]["depends_on"]
        assert depends["migrate"]["condition"] == "service_completed_successfully"
        assert depends["redis"]["condition"] == "service_healthy"
        assert depends["createbucket"]["condition"] == "service_completed_successfully"
    assert services["migrate"]["depends_on"]["postgres"]["condition"] == "service_healthy"
    assert services["createbucket"]["depends_on"]["minio"]["condition"] == "service_healthy"
    for name in ("migrate", "createbucket"):
        assert services[name]["restart"] == "no"


def test_commands_name_modules_that_exist(compose: dict) -> None:
    services = compose["services"]
    api = services["api"]["command"]
    assert api[0] == "uvicorn" and _module_file(api[1]).is_file()
    worker = services["worker"]["command"]
    assert worker[:2] == ["celery", "-A"] and _module_file(worker[2]).is_file()
    assert services["migrate"]["command"] == ["alembic", "upgrade", "head"]
    assert (REPO / "alembic.ini").is_file() and (REPO / "migrations" / "env.py").is_file()


def test_api_worker_and_migration_share_one_valid_environment(compose: dict) -> None:
    services = compose["services"]
    env = services["api"]["environment"]
    assert env == services["worker"]["environment"] == services["migrate"]["environment"]
    assert env["DATABASE_URL"].split("@")[1].startswith("postgres:5432/")
    assert env["REDIS_URL"].startswith("redis://redis:6379")
    # The same validation the processes apply at start (visibility > task limit,
    # a bucket for the s3 backend...).
    settings = Settings.model_validate(env)
    assert str(settings.data_dir) == "/data"
    assert settings.blob_backend == "s3"


def test_the_drain_slots_are_the_workers_processes(compose: dict) -> None:
    """Fewer slots leave processes idle under interactive load; more let
    drains wait behind each other in the queue (broker.drain)."""
    services = compose["services"]
    settings = Settings.model_validate(services["api"]["environment"])
    worker = services["worker"]["command"]
    concurrency = int(worker[worker.index("--concurrency") + 1])
    assert settings.drain_slots == settings.worker_concurrency == concurrency


def test_blobs_go_to_the_bucket_createbucket_makes_with_minios_credentials(
    compose: dict,
) -> None:
    services = compose["services"]
    settings = Settings.model_validate(services["api"]["environment"])
    env = services["api"]["environment"]
    minio = services["minio"]
    endpoint = urlsplit(str(settings.s3_endpoint_url))
    assert (endpoint.hostname, endpoint.port) == ("minio", 9000)
    assert minio["command"][:2] == ["server", "/data"]
    assert any(v.endswith(":/data") for v in minio["volumes"])
    credentials = (
        minio["environment"]["MINIO_ROOT_USER"],
        minio["environment"]["MINIO_ROOT_PASSWORD"],
    )
    assert (env["AWS_ACCESS_KEY_ID"], env["AWS_SECRET_ACCESS_KEY"]) == credentials

    mc = services["createbucket"]
    assert mc["command"][:2] == ["mb", "--ignore-existing"]
    alias, bucket = mc["command"][-1].split("/")
    target = urlsplit(mc["environment"][f"MC_HOST_{alias}"])
    assert (target.hostname, target.port) == ("minio", 9000)
    assert (target.username, target.password) == credentials
    assert bucket == settings.s3_bucket


def test_api_and_worker_share_no_volume_only_the_object_store(compose: dict) -> None:
    """A worker on another host has no disk in common with the API: nothing may need one."""
    services = compose["services"]
    for name in ("api", "worker", "migrate"):
        assert "volumes" not in services[name], name
    assert "blobs" not in compose["volumes"]


def _stages(dockerfile: str) -> list[list[str]]:
    """The Dockerfile's instructions, one list per stage (continuation lines joined)."""
    text = dockerfile.replace("\\\n", " ")
    stages: list[list[str]] = []
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("FROM "):
            stages.append([])
        stages[-1].append(line)
    return stages


def test_the_image_is_built_from_the_runtime_group_of_the_lock_in_two_stages() -> None:
    builder, final = _stages((REPO / "Dockerfile").read_text())
    assert builder[0].endswith(" AS builder")
    syncs = [line for line in builder if line.startswith("RUN uv sync")]
    assert syncs, builder
    for sync in syncs:
        # The lock as it is (hashes checked), and neither the dev group nor the
        # embedded servers (the image's servers are the official images).
        assert "--frozen" in sync and "--no-dev" in sync, sync
        assert "--group" not in sync and "--all-groups" not in sync, sync
    assert "COPY pyproject.toml uv.lock ./" in builder
    # The final stage takes the venv, not uv or the build's caches.
    assert "COPY --from=builder /app/.venv /app/.venv" in final
    assert not any("uv" in line.split() for line in final if line.startswith("RUN"))


def test_dockerfile_copies_what_the_commands_need() -> None:
    _builder, final = _stages((REPO / "Dockerfile").read_text())
    sources = {
        source
        for line in final
        if line.startswith("COPY ") and "--from=" not in line
        for source in shlex.split(line)[1:-1]
    }
    needed = {"pyproject.toml", "alembic.ini"}
    needed |= {"services", "api", "worker", "broker", "cli", "client", "devstack", "migrations"}
    assert needed <= sources
    # The commands (uvicorn, celery, alembic) are the venv's.
    assert any("PATH=/app/.venv/bin:$PATH" in line for line in final if line.startswith("ENV"))


def test_the_build_context_leaves_out_the_venvs_and_the_data_directory() -> None:
    ignored = {
        line.strip()
        for line in (REPO / ".dockerignore").read_text().splitlines()
        if line.strip() and not line.startswith("#")
    }
    assert {".venv", ".venv-uv", "data", ".git"} <= ignored
    # ...and nothing the Dockerfile copies.
    copied = {
        source
        for stage in _stages((REPO / "Dockerfile").read_text())
        for line in stage
        if line.startswith("COPY ") and "--from=" not in line
        for source in shlex.split(line)[1:-1]
    }
    assert not copied & ignored
