"""Batches: many comparisons (new or recomputed) or re-parses asked for at once.

A batch keeps its counters on its own row (``remaining``, ``succeeded``,
``failed``): an item's end decrements ``remaining`` in the statement that
also tells whether it reached zero, so exactly one item's transaction sees
the batch complete and writes its ``batch.completed`` event (see
``services.batches.ending``). Each item is a row too: the row, not a Redis
message, says the work exists (the sweeper re-publishes what the queue lost).
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final, Literal, get_args

from sqlalchemy import CheckConstraint, ForeignKey, Index, func, text
from sqlalchemy.orm import Mapped, mapped_column

from services.comparison_lifecycle.status import OPEN, ComparisonStatus
from services.db.base import Base
from services.db.models import utcnow

BatchKind = Literal["compare", "recompute", "reparse"]
BATCH_KINDS: Final[tuple[str, ...]] = get_args(BatchKind)
ItemKind = Literal["comparison", "reparse"]
ITEM_KINDS: Final[tuple[str, ...]] = get_args(ItemKind)
# An item's status is its comparison's (a comparison item ends with the
# comparison's final status, copied in SQL), so it is the same enum.
ItemStatus = ComparisonStatus
ITEM_STATUSES: Final[tuple[str, ...]] = tuple(ComparisonStatus)
OPEN_ITEM_STATUSES: Final = OPEN


def _in(values: tuple[str, ...]) -> str:
    return ", ".join(f"'{v}'" for v in values)


class BatchRow(Base):
    __tablename__ = "batches"
    __table_args__ = (
        CheckConstraint(f"kind IN ({_in(BATCH_KINDS)})", name="kind"),
        CheckConstraint("remaining >= 0 AND succeeded + failed + remaining = total", name="counts"),
        Index(None, "tenant_id", "created_at", "id"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    tenant_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("tenants.id"))
    kind: Mapped[str]
    # What was asked for: the options of a "compare" batch, the selection of the others.
    request: Mapped[dict[str, Any]]
    total: Mapped[int]
    remaining: Mapped[int]
    succeeded: Mapped[int] = mapped_column(default=0, server_default="0")
    failed: Mapped[int] = mapped_column(default=0, server_default="0")
    created_at: Mapped[datetime] = mapped_column(default=utcnow, server_default=func.now())
    finished_at: Mapped[datetime | None]  # set by the item that brought remaining to 0


class BatchItemRow(Base):
    """One comparison to run (``comparison``) or one recording to parse again (``reparse``)."""

    __tablename__ = "batch_items"
    __table_args__ = (
        CheckConstraint(f"kind IN ({_in(ITEM_KINDS)})", name="kind"),
        CheckConstraint(f"status IN ({_in(ITEM_STATUSES)})", name="status"),
        # The counts of GET /v1/batches/{id}.
        Index(None, "batch_id", "status"),
        # Open items only: what the sweepers and the end of a run look up.
        Index(
            None,
            "comparison_id",
            postgresql_where=text(f"status IN ({_in(OPEN)})"),
        ),
        Index(
            "ix_batch_items_open_queued_at",
            "queued_at",
            postgresql_where=text(f"status IN ({_in(OPEN)})"),
        ),
        Index(None, "recording_id"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    batch_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("batches.id", ondelete="CASCADE"))
    kind: Mapped[str]
    comparison_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("comparisons.id", ondelete="CASCADE")
    )
    # A reparse item's recording; NULL once it is deleted (the item then fails).
    recording_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("recordings.id", ondelete="SET NULL")
    )
    status: Mapped[str] = mapped_column(
        default=ComparisonStatus.QUEUED, server_default=ComparisonStatus.QUEUED.value
    )
    attempts: Mapped[int] = mapped_column(default=0, server_default="0")
    error_code: Mapped[str | None]
    error_message: Mapped[str | None]
    queued_at: Mapped[datetime] = mapped_column(default=utcnow, server_default=func.now())
    started_at: Mapped[datetime | None]
    finished_at: Mapped[datetime | None]
