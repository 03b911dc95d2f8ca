"""The one place that reads the environment.

``get_settings()`` reads it once; everything else receives a ``Settings`` (or
the values it needs from one) as an argument.
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path
from typing import Literal

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(extra="ignore", populate_by_name=True, frozen=True)

    # Unset: `make run` starts embedded PostgreSQL and Redis under data_dir.
    database_url: str | None = Field(default=None, validation_alias="DATABASE_URL")
    redis_url: str | None = Field(default=None, validation_alias="REDIS_URL")
    data_dir: Path = Field(default=Path("data"), validation_alias="C3DSIM_DATA_DIR")
    upload_limit_bytes: int = Field(
        default=256 * 2**20, gt=0, validation_alias="C3DSIM_UPLOAD_LIMIT_BYTES"
    )
    worker_concurrency: int = Field(default=2, gt=0, validation_alias="C3DSIM_WORKER_CONCURRENCY")
    # Interactive comparisons run in drain tasks (broker.drain): at most this
    # many at once (unset: the worker's concurrency; set it to the sum of every
    # worker's concurrency where there are several), each running up to
    # drain_max_comparisons or for drain_max_s, then letting a batch item in.
    drain_slots_setting: int | None = Field(
        default=None, gt=0, validation_alias="C3DSIM_DRAIN_SLOTS"
    )
    drain_max_comparisons: int = Field(
        default=16, gt=0, validation_alias="C3DSIM_DRAIN_MAX_COMPARISONS"
    )
    drain_max_s: float = Field(default=2.0, gt=0, validation_alias="C3DSIM_DRAIN_MAX_S")
    port: int = Field(default=8000, gt=0, lt=65536, validation_alias="PORT")
    # Parsing uploads: a file gets parse_floor_s + parse_s_per_mb per MB of it
    # (ezc3d reads about 30 ms/MB plus 50 ms here; this is 10-20 times that),
    # never more than parse_timeout_s, for both readers together.
    parse_timeout_s: float = Field(default=30.0, gt=0, validation_alias="C3DSIM_PARSE_TIMEOUT_S")
    parse_floor_s: float = Field(default=3.0, gt=0, validation_alias="C3DSIM_PARSE_FLOOR_S")
    parse_s_per_mb: float = Field(default=0.5, ge=0, validation_alias="C3DSIM_PARSE_S_PER_MB")
    # Reader processes the API parses in at once; each uses a core while it runs.
    parse_slots: int = Field(
        default_factory=lambda: max(2, os.cpu_count() or 2),
        gt=0,
        validation_alias="C3DSIM_PARSE_SLOTS",
    )
    # How many of those one tenant may hold at once (the rest stay for the others),
    # and how many more of its uploads may wait for one before it is told 429.
    parse_slots_per_tenant: int | None = Field(
        default=None, gt=0, validation_alias="C3DSIM_PARSE_SLOTS_PER_TENANT"
    )
    parse_queue_per_tenant: int = Field(
        default=8, ge=0, validation_alias="C3DSIM_PARSE_QUEUE_PER_TENANT"
    )
    task_time_limit_s: int = Field(default=300, gt=0, validation_alias="C3DSIM_TASK_TIME_LIMIT_S")
    visibility_timeout_s: int = Field(
        default=3600, gt=0, validation_alias="C3DSIM_VISIBILITY_TIMEOUT_S"
    )
    log_level: str = Field(default="INFO", validation_alias="C3DSIM_LOG_LEVEL")
    # The API's address as clients see it, for absolute URLs in webhook payloads.
    public_url: str | None = Field(default=None, validation_alias="C3DSIM_PUBLIC_URL")

    # Fault tolerance: the sweeper re-publishes comparisons stuck in `queued`
    # and recovers `running` ones whose worker died; `max_attempts` ends a job
    # that keeps killing workers.
    sweep_interval_s: float = Field(default=5.0, gt=0, validation_alias="C3DSIM_SWEEP_INTERVAL_S")
    stuck_queued_after_s: float = Field(
        default=30.0, gt=0, validation_alias="C3DSIM_STUCK_QUEUED_AFTER_S"
    )
    max_attempts: int = Field(default=3, gt=0, validation_alias="C3DSIM_MAX_ATTEMPTS")
    # A comparison run's own writes (its claim, its result and status, its
    # failure) committed without waiting for the WAL flush (PostgreSQL's
    # synchronous_commit = off, on the worker's run connections only): should
    # PostgreSQL itself crash, the last fraction of a second of them may be
    # lost, and the sweeper runs those comparisons again to the same result.
    # Off: every commit waits for the disk, as everything else's always does.
    run_asynchronous_commit: bool = Field(
        default=True, validation_alias="C3DSIM_RUN_ASYNCHRONOUS_COMMIT"
    )
    idempotency_ttl_s: int = Field(
        default=24 * 3600, gt=0, validation_alias="C3DSIM_IDEMPOTENCY_TTL_S"
    )

    # Webhooks: hosts or networks (comma separated, e.g. "127.0.0.1,::1") that
    # callbacks may reach although they are loopback/private/link-local.
    webhook_allow_hosts: str = Field(default="", validation_alias="C3DSIM_WEBHOOK_ALLOW_HOSTS")
    webhook_timeout_s: float = Field(
        default=10.0, gt=0, validation_alias="C3DSIM_WEBHOOK_TIMEOUT_S"
    )
    webhook_max_attempts: int = Field(
        default=8, gt=0, validation_alias="C3DSIM_WEBHOOK_MAX_ATTEMPTS"
    )

    # Batches: the most items (pairs, selected comparisons or recordings) one may hold.
    batch_max_items: int = Field(default=10_000, gt=0, validation_alias="C3DSIM_BATCH_MAX_ITEMS")

    # Security: per-key requests per minute (0: no limit).
    rate_limit_per_minute: int = Field(default=0, ge=0, validation_alias="C3DSIM_RATE_LIMIT")
    # Unknown or revoked keys a client address may try per minute before it is
    # answered 429 without a database lookup (0: no limit).
    unknown_key_limit_per_minute: int = Field(
        default=30, ge=0, validation_alias="C3DSIM_UNKNOWN_KEY_LIMIT"
    )

    # Blob storage: a directory under data_dir (one machine), or an S3 bucket
    # every host reaches (workers elsewhere). S3 credentials are not settings:
    # boto3 reads AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY (or a profile, a role).
    blob_backend: Literal["local", "s3"] = Field(
        default="local", validation_alias="C3DSIM_BLOB_BACKEND"
    )
    s3_bucket: str | None = Field(default=None, validation_alias="C3DSIM_S3_BUCKET")
    # Unset: AWS itself; else an S3-compatible server such as http://minio:9000.
    s3_endpoint_url: str | None = Field(default=None, validation_alias="C3DSIM_S3_ENDPOINT_URL")
    s3_region: str = Field(default="us-east-1", validation_alias="C3DSIM_S3_REGION")
    # Objects are named <prefix>/<key>, so that one bucket can hold several deployments.
    s3_prefix: str = Field(default="", validation_alias="C3DSIM_S3_PREFIX")
    # Bearer token /metrics asks for; unset, /metrics is open (an internal
    # network's scraper; it shows counts over all tenants, never a tenant's data).
    metrics_token: SecretStr | None = Field(default=None, validation_alias="C3DSIM_METRICS_TOKEN")

    @model_validator(mode="after")
    def _redelivery_after_the_longest_task(self) -> Settings:
        # Redis redelivers an unacknowledged task after the visibility timeout;
        # shorter than a task's hard limit, a slow task would run twice.
        # A drain's limits are the task's plus drain_max_s (see longest_run_s).
        if self.visibility_timeout_s <= self.longest_run_s:
            raise ValueError(
                f"C3DSIM_VISIBILITY_TIMEOUT_S ({self.visibility_timeout_s}) must exceed "
                f"C3DSIM_TASK_TIME_LIMIT_S ({self.task_time_limit_s}) plus "
                f"C3DSIM_DRAIN_MAX_S ({self.drain_max_s:g})"
            )
        return self

    @property
    def drain_slots(self) -> int:
        return (
            self.worker_concurrency
            if self.drain_slots_setting is None
            else self.drain_slots_setting
        )

    @property
    def longest_run_s(self) -> float:
        """The longest a comparison can be running in a live task: the time limit,
        plus drain_max_s for one in a drain.

        A drain starts comparisons only during its first drain_max_s and its
        limits are the task's plus that much, so that each comparison in it
        has at least the task time limit (and at most drain_max_s more).
        """
        return self.task_time_limit_s + self.drain_max_s

    @property
    def drain_slot_ttl_s(self) -> float:
        """How long a drain's slot outlives its last sign of life (a killed drain's).

        Refreshed at every comparison the drain takes, so above the longest
        run; a slot held past it by a killed drain only delays new drains
        (the sweeper runs the rows meanwhile, see broker.drain).
        """
        return self.longest_run_s + 10.0

    @model_validator(mode="after")
    def _object_store_is_named(self) -> Settings:
        # Checked at start, in every process: a worker on another host with
        # half a configuration would otherwise fail only at its first task.
        if self.blob_backend != "s3":
            return self
        if not self.s3_bucket:
            raise ValueError("C3DSIM_BLOB_BACKEND=s3 needs C3DSIM_S3_BUCKET")
        if self.s3_endpoint_url and not self.s3_endpoint_url.startswith(("http://", "https://")):
            raise ValueError(
                f"C3DSIM_S3_ENDPOINT_URL must start with http:// or https://: "
                f"{self.s3_endpoint_url!r}"
            )
        from services.storage.s3 import normalise_prefix  # boto3 only where S3 is used

        try:
            normalise_prefix(self.s3_prefix)
        except ValueError as error:
            raise ValueError(f"C3DSIM_S3_PREFIX: {error}") from None
        return self

    def tenant_parse_slots(self) -> int:
        """Slots one tenant may hold: half of them unless set, and at least one."""
        if self.parse_slots_per_tenant is not None:
            return min(self.parse_slots_per_tenant, self.parse_slots)
        return max(1, self.parse_slots // 2)

    def sqlalchemy_url(self) -> str:
        """DATABASE_URL with the psycopg 3 driver named, as SQLAlchemy wants it."""
        if self.database_url is None:
            raise RuntimeError("DATABASE_URL is not set")
        return to_sqlalchemy_url(self.database_url)


def to_sqlalchemy_url(url: str) -> str:
    for prefix in ("postgresql+psycopg://", "postgresql://", "postgres://"):
        if url.startswith(prefix):
            return "postgresql+psycopg://" + url[len(prefix) :]
    raise ValueError(f"not a PostgreSQL URL: {url.split('@')[-1]!r}")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    return Settings()
