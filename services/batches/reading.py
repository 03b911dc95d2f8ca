"""Reading batches: one, a page of them, and their items' counts per status."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, cast

from sqlalchemy import Table, case, func, select
from sqlalchemy.orm import Session

from services.comparison_lifecycle import FINAL, ComparisonStatus
from services.db.models import ComparisonRow
from services.db.models_batches import BatchItemRow, BatchRow
from services.pagination import Page, SortKey, fetch_page

_COMPARISONS = cast(Table, ComparisonRow.__table__)


_ITEMS = cast(Table, BatchItemRow.__table__)


_NEWEST_FIRST: Final = SortKey(
    name="-created_at", column=BatchRow.created_at, descending=True, kind="time", nullable=False
)


@dataclass(frozen=True, slots=True)
class BatchCounts:
    queued: int = 0
    running: int = 0
    succeeded: int = 0
    failed: int = 0


def get_batch(*, session: Session, tenant_id: uuid.UUID, batch_id: uuid.UUID) -> BatchRow | None:
    row = session.get(BatchRow, batch_id)
    return row if row is not None and row.tenant_id == tenant_id else None


def list_batches(
    *, session: Session, tenant_id: uuid.UUID, cursor: str | None = None, limit: int = 50
) -> Page[BatchRow]:
    """The tenant's batches, newest first."""
    query = select(BatchRow).where(BatchRow.tenant_id == tenant_id)
    return fetch_page(
        session, query, key=_NEWEST_FIRST, id_column=BatchRow.id, cursor=cursor, limit=limit
    )


def batch_counts(
    *, session: Session, batch_ids: Sequence[uuid.UUID]
) -> dict[uuid.UUID, BatchCounts]:
    """Items per status of each batch, in one query.

    An open comparison item counts as its comparison is (queued or running):
    the worker does not spend a write per item to say it started one.
    """
    i = _ITEMS.c
    c = _COMPARISONS.c
    status = case(
        (i.status.in_(FINAL), i.status),
        (i.kind == "comparison", func.coalesce(c.status, i.status)),
        else_=i.status,
    )
    # A comparison already final whose item is not closed yet: running, for a moment.
    shown = case(
        (status.in_(FINAL) & i.status.notin_(FINAL), ComparisonStatus.RUNNING), else_=status
    )
    rows = session.execute(
        select(i.batch_id, shown, func.count())
        .select_from(_ITEMS.outerjoin(_COMPARISONS, c.id == i.comparison_id))
        .where(i.batch_id.in_(batch_ids))
        .group_by(i.batch_id, shown)
    )
    found: dict[uuid.UUID, dict[str, int]] = {batch_id: {} for batch_id in batch_ids}
    for batch_id, name, count in rows:
        found[batch_id][name] = int(count)
    return {batch_id: BatchCounts(**counts) for batch_id, counts in found.items()}
