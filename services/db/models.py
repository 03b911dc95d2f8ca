"""The tables: tenants, recordings, comparisons and their results.

Primary keys are uuid4 generated in Python, so a row's id is known before the
flush. ``created_at`` is set in Python too: rows inserted in one transaction
then keep their order (``now()`` is the transaction's start time), which the
newest-first listings rely on. The server defaults are for hand-written SQL.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from typing import Any, ClassVar, Final

from sqlalchemy import (
    JSON,
    BigInteger,
    CheckConstraint,
    ForeignKey,
    Index,
    MetaData,
    Text,
    UniqueConstraint,
    func,
    text,
)
from sqlalchemy.dialects.postgresql import ARRAY
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from services.comparison_lifecycle.status import ComparisonStatus
from services.db.base import Base

DEFAULT_TENANT_ID: Final = uuid.UUID("00000000-0000-0000-0000-000000000001")

COMPARISON_STATUSES: Final[tuple[str, ...]] = tuple(ComparisonStatus)


def utcnow() -> datetime:
    return datetime.now(UTC)


def _id() -> Mapped[uuid.UUID]:
    return mapped_column(primary_key=True, default=uuid.uuid4)


def _created_at() -> Mapped[datetime]:
    return mapped_column(default=utcnow, server_default=func.now())


class TenantRow(Base):
    __tablename__ = "tenants"

    id: Mapped[uuid.UUID] = _id()
    name: Mapped[str] = mapped_column(unique=True)
    created_at: Mapped[datetime] = _created_at()
    # Signs deliveries to comparisons' callback_url (registered endpoints have
    # their own); made on first use.
    callback_secret: Mapped[str | None] = mapped_column(default=None)


class RecordingRow(Base):
    """One uploaded C3D file of one tenant, with what was read from it."""

    __tablename__ = "recordings"
    __table_args__ = (
        UniqueConstraint("tenant_id", "sha256"),
        Index(None, "tenant_id", "subject"),
        Index(None, "tenant_id", "session"),
        Index(None, "tags", postgresql_using="gin"),
        Index(None, "tenant_id", "created_at", "id"),
    )

    id: Mapped[uuid.UUID] = _id()
    tenant_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("tenants.id"))
    sha256: Mapped[str]  # hex, of the original file
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    filename: Mapped[str | None]
    subject: Mapped[str | None]
    session: Mapped[str | None]
    trial: Mapped[str | None]
    tags: Mapped[list[str]] = mapped_column(
        ARRAY(Text), default=list, server_default=text("'{}'::text[]")
    )
    # "metadata" is taken by the declarative base; the column keeps the name.
    meta: Mapped[dict[str, Any]] = mapped_column(
        "metadata", default=dict, server_default=text("'{}'::jsonb")
    )
    frames: Mapped[int]
    rate_hz: Mapped[float]
    units: Mapped[str]  # POINT:UNITS as declared
    markers: Mapped[list[Any]]  # the labels, in column order
    gap_summary: Mapped[dict[str, Any]]
    summary: Mapped[dict[str, Any]]  # Recording.summary()
    reader: Mapped[str]
    reader_version: Mapped[str]
    arrays_key: Mapped[str]  # blob key of the parsed arrays (.npz)
    created_at: Mapped[datetime] = _created_at()


class ComparisonRow(Base):
    """A requested comparison; the pooled columns are its current result's."""

    __tablename__ = "comparisons"
    __table_args__ = (
        CheckConstraint(
            "status IN ({})".format(", ".join(f"'{s}'" for s in COMPARISON_STATUSES)),
            name="status",
        ),
        Index(None, "tenant_id", "status"),
        Index(None, "tenant_id", "created_at", "id"),
    )

    id: Mapped[uuid.UUID] = _id()
    tenant_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("tenants.id"))
    # NULL once the recording is deleted: the comparison keeps its numbers.
    reference_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("recordings.id", ondelete="SET NULL"), index=True
    )
    candidate_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("recordings.id", ondelete="SET NULL"), index=True
    )
    options: Mapped[dict[str, Any]]
    options_schema_version: Mapped[int]
    status: Mapped[str] = mapped_column(
        default=ComparisonStatus.QUEUED, server_default=ComparisonStatus.QUEUED.value
    )
    callback_url: Mapped[str | None]
    attempts: Mapped[int] = mapped_column(default=0, server_default="0")
    error_code: Mapped[str | None]
    error_message: Mapped[str | None]
    created_at: Mapped[datetime] = _created_at()
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
    requeued_at: Mapped[datetime | None]  # when the sweeper last published it again
    algorithm_version: Mapped[str | None]
    pearson: Mapped[float | None]
    mse: Mapped[float | None]  # mm²
    rmse: Mapped[float | None]  # mm
    coverage: Mapped[float | None]
    frames_compared: Mapped[int | None]
    markers_compared: Mapped[int | None]


class ComparisonResultRow(Base):
    """What one algorithm version found for one comparison; older versions stay readable."""

    __tablename__ = "comparison_results"
    __table_args__ = (UniqueConstraint("comparison_id", "algorithm_version"),)

    id: Mapped[uuid.UUID] = _id()
    comparison_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("comparisons.id", ondelete="CASCADE")
    )
    algorithm_version: Mapped[str]
    # services.results.model.ComparisonResult.to_json() (schema 2), or a schema-1
    # result stored before; json, not jsonb: the text is kept as written (0007).
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    pearson: Mapped[float | None]
    mse: Mapped[float | None]
    rmse: Mapped[float | None]
    coverage: Mapped[float]
    frames_compared: Mapped[int]
    markers_compared: Mapped[int]
    ezc3d_version: Mapped[str]
    numpy_version: Mapped[str]
    duration_ms: Mapped[float]  # loading both arrays and comparing
    computed_at: Mapped[datetime] = mapped_column(default=utcnow, server_default=func.now())


class _View(DeclarativeBase):
    """Views: read like tables, but kept out of ``Base.metadata`` (what the migrations
    build as tables, and compare the schema against)."""

    metadata = MetaData()
    type_annotation_map: ClassVar[dict[Any, Any]] = Base.type_annotation_map


class ComparisonMarkerRow(_View):
    """One matched marker of a result, in the reference's order (``position``).

    A view (migration 0008): the result's own ``per_marker`` entries, expanded
    when read, so it is never out of step with the result and costs a run nothing.
    """

    __tablename__ = "comparison_markers"

    result_id: Mapped[uuid.UUID] = mapped_column(primary_key=True)
    position: Mapped[int] = mapped_column(primary_key=True)
    label: Mapped[str]
    pearson: Mapped[float | None]
    mse: Mapped[float | None]
    rmse: Mapped[float | None]
    frames: Mapped[int]
    # The marker's per_axis as its result holds it: schema 2 {"pearson": [x, y, z], ...};
    # schema 1 {"x": {"pearson": r, "mse": mse}, ...}.
    per_axis: Mapped[dict[str, Any]]


# The tables of other features, so that Base.metadata is complete wherever models is imported.
import services.db.models_batches  # noqa: E402
import services.db.models_idempotency  # noqa: E402
import services.db.models_keys  # noqa: E402
import services.db.models_webhooks  # noqa: E402, F401
