"""Ending items, and the batch exactly once."""

from __future__ import annotations

import logging
import uuid
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Final, cast

from sqlalchemy import Table, case, text, update
from sqlalchemy.orm import Session

from services.batches.events import BATCH_COMPLETED, completed_event
from services.comparison_lifecycle import FINAL, OPEN, ComparisonStatus
from services.db.models import utcnow
from services.db.models_batches import BatchItemRow, BatchRow
from services.webhooks.events import enqueue_event

log = logging.getLogger(__name__)

# Items changed per sweep; the next sweep takes the rest.
SWEEP_LIMIT: Final = 500


def _sql_list(statuses: tuple[ComparisonStatus, ...]) -> str:
    return "(" + ", ".join(f"'{status}'" for status in statuses) + ")"


_ITEMS = cast(Table, BatchItemRow.__table__)


_BATCHES = cast(Table, BatchRow.__table__)


# Ends open comparison items whose comparison has a final status: the item
# takes the comparison's outcome. FOR UPDATE SKIP LOCKED: a sweep never waits
# on (nor double-counts) an item a worker is ending right now.
_CLOSE_COMPARISON_ITEMS: Final = text(
    """
    UPDATE batch_items AS i
    SET status = c.status, error_code = c.error_code, error_message = c.error_message,
        finished_at = :now
    FROM comparisons AS c
    WHERE i.id IN (
        SELECT i2.id FROM batch_items AS i2 JOIN comparisons AS c2 ON c2.id = i2.comparison_id
        WHERE i2.status IN {open} AND c2.status IN {final}
          AND (CAST(:comparison_id AS uuid) IS NULL OR i2.comparison_id = :comparison_id)
        LIMIT :limit
        FOR UPDATE OF i2 SKIP LOCKED
    )
    AND c.id = i.comparison_id AND i.status IN {open}
    RETURNING i.batch_id, i.status
    """.format(open=_sql_list(OPEN), final=_sql_list(FINAL))
)


# (batch_id, status) of an item just ended.
Ended = tuple[uuid.UUID, str]


@dataclass(frozen=True, slots=True)
class ItemOutcome:
    status: str  # the item's status after this run
    deliveries: int = 0  # webhook deliveries enqueued (comparison events, batch.completed)
    # Items this run added to the batch (a reparse's comparisons): publish after the commit.
    added: tuple[uuid.UUID, ...] = ()


def end_comparison_item(
    session_factory: Callable[[], Session], comparison_id: uuid.UUID, public_url: str | None
) -> tuple[str | None, int]:
    with session_factory() as session, session.begin():
        closed = close_comparison_items(session, comparison_id=comparison_id, now=utcnow())
        return (closed[0][1] if closed else None), count_ended(session, closed, public_url)


def close_comparison_items(
    session: Session,
    *,
    comparison_id: uuid.UUID | None,
    now: datetime,
    limit: int = SWEEP_LIMIT,
) -> list[Ended]:
    rows = session.execute(
        _CLOSE_COMPARISON_ITEMS, {"comparison_id": comparison_id, "now": now, "limit": limit}
    )
    return [(batch_id, status) for batch_id, status in rows]


def count_ended(session: Session, ended: Sequence[Ended], public_url: str | None) -> int:
    """Take the ended items off their batches' counts; complete the batches that reach zero.

    Returns the webhook deliveries enqueued. Batches are updated in id order,
    so two sweeps (or a sweep and a worker) never wait on each other in a cycle.
    """
    per_batch: dict[uuid.UUID, Counter[str]] = {}
    for batch_id, status in ended:
        per_batch.setdefault(batch_id, Counter())[status] += 1
    deliveries = 0
    now = utcnow()
    b = _BATCHES.c
    for batch_id in sorted(per_batch):
        counts = per_batch[batch_id]
        n = counts[ComparisonStatus.SUCCEEDED] + counts[ComparisonStatus.FAILED]
        remaining = session.scalar(
            update(_BATCHES)
            .where(b.id == batch_id)
            .values(
                remaining=b.remaining - n,
                succeeded=b.succeeded + counts[ComparisonStatus.SUCCEEDED],
                failed=b.failed + counts[ComparisonStatus.FAILED],
                # Evaluated on the row this update locked: zero for one transaction only.
                finished_at=case((b.remaining - n == 0, now), else_=b.finished_at),
            )
            .returning(b.remaining)
        )
        if remaining == 0:
            batch = session.get(BatchRow, batch_id, populate_existing=True)
            assert batch is not None
            deliveries += enqueue_event(
                session=session,
                tenant_id=batch.tenant_id,
                event_type=BATCH_COMPLETED,
                payload=completed_event(batch, public_url=public_url),
            )
            log.info(
                "batch completed",
                extra={"batch_id": str(batch_id), "total": batch.total, "failed": batch.failed},
            )
    return deliveries


def end_item(
    session_factory: Callable[[], Session],
    item_id: uuid.UUID,
    status: str,
    code: str | None,
    message: str | None,
    public_url: str | None,
) -> ItemOutcome:
    with session_factory() as session, session.begin():
        return end_in(session, item_id, status, code, message, public_url)


def end_in(
    session: Session,
    item_id: uuid.UUID,
    status: str,
    code: str | None,
    message: str | None,
    public_url: str | None,
) -> ItemOutcome:
    i = _ITEMS.c
    ended = session.execute(
        update(_ITEMS)
        .where(i.id == item_id, i.status.in_(OPEN))
        .values(status=status, error_code=code, error_message=message, finished_at=utcnow())
        .returning(i.batch_id, i.status)
    )
    return ItemOutcome(status, count_ended(session, list(ended), public_url))
