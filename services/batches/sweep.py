"""The batch sweep: end what has ended, give up on hopeless items, re-publish what was lost."""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import cast

from sqlalchemy import Table, select, update
from sqlalchemy.orm import Session

from services.batches.ending import SWEEP_LIMIT, Ended, close_comparison_items, count_ended
from services.comparison_lifecycle import OPEN, ComparisonStatus
from services.comparison_lifecycle.transitions import TOO_MANY_ATTEMPTS
from services.db.models import ComparisonRow, utcnow
from services.db.models_batches import BatchItemRow

log = logging.getLogger(__name__)


_ITEMS = cast(Table, BatchItemRow.__table__)


_COMPARISONS = cast(Table, ComparisonRow.__table__)


@dataclass(frozen=True, slots=True)
class BatchSweepLimits:
    stuck_after_s: float  # open this long since (re)published, and the queue is empty: publish
    running_deadline_s: float  # a reparse item running this long: its worker is dead
    max_attempts: int


@dataclass(slots=True)
class BatchSwept:
    closed: int = 0  # items ended from their comparison's final status
    republished: list[uuid.UUID] = field(default_factory=list)
    failed: int = 0  # reparse items that kept killing their worker
    deliveries: int = 0


def sweep_batches(
    *,
    session_factory: Callable[[], Session],
    publish: Callable[[Sequence[uuid.UUID]], None],
    queue_is_empty: Callable[[], bool],
    limits: BatchSweepLimits,
    public_url: str | None = None,
    now: datetime | None = None,
) -> BatchSwept:
    """One round: end what has ended, give up on hopeless items, re-publish what the queue lost.

    An open item is lost only if no message for it is waiting, and a long
    batch legitimately waits for minutes; so items are re-published only when
    the batch queue is empty (``queue_is_empty``) and they were last
    published more than ``stuck_after_s`` ago. A duplicate is harmless: the
    item's task checks its state first.
    """
    now = now or utcnow()
    swept = BatchSwept()
    with session_factory() as session, session.begin():
        closed = close_comparison_items(session, comparison_id=None, now=now)
        hopeless = _fail_hopeless_reparses(session, limits, now)
        swept.closed = len(closed)
        swept.failed = len(hopeless)
        swept.deliveries = count_ended(session, [*closed, *hopeless], public_url)
    if not queue_is_empty():
        return swept
    with session_factory() as session, session.begin():
        swept.republished = _touch_lost(session, limits, now)
    if swept.republished:
        try:
            publish(swept.republished)
        except Exception as exc:
            # Redis is down: the rows say the work exists; the next sweep tries again.
            log.warning("could not re-publish batch items: %s", type(exc).__name__)
        log.info("batch sweep", extra={"republished": len(swept.republished)})
    return swept


def _fail_hopeless_reparses(
    session: Session, limits: BatchSweepLimits, now: datetime
) -> list[Ended]:
    i = _ITEMS.c
    cutoff = now - timedelta(seconds=limits.running_deadline_s)
    dead = (
        select(i.id)
        .where(
            i.kind == "reparse",
            i.status == ComparisonStatus.RUNNING,
            i.started_at < cutoff,
            i.attempts >= limits.max_attempts,
        )
        .limit(SWEEP_LIMIT)
        .with_for_update(skip_locked=True)
    )
    rows = session.execute(
        update(_ITEMS)
        .where(i.id.in_(dead.scalar_subquery()))
        .values(
            status=ComparisonStatus.FAILED,
            finished_at=now,
            error_code=TOO_MANY_ATTEMPTS,
            error_message="its worker died or was stopped at the time limit on every attempt",
        )
        .returning(i.batch_id, i.status)
    )
    return [(batch_id, status) for batch_id, status in rows]


def _touch_lost(session: Session, limits: BatchSweepLimits, now: datetime) -> list[uuid.UUID]:
    """Open items no message will run: queued comparisons and reparses, or dead reparses."""
    i = _ITEMS.c
    c = _COMPARISONS.c
    stuck_cutoff = now - timedelta(seconds=limits.stuck_after_s)
    dead_cutoff = now - timedelta(seconds=limits.running_deadline_s)
    comparison_queued = select(c.status).where(c.id == i.comparison_id).scalar_subquery()
    lost = (
        select(i.id)
        .where(
            i.status.in_(OPEN),
            i.queued_at < stuck_cutoff,
            # A comparison running is its worker's (the comparisons sweeper
            # recovers a dead one); a reparse running past the limit is dead.
            ((i.kind == "comparison") & (comparison_queued == ComparisonStatus.QUEUED))
            | ((i.kind == "reparse") & (i.status == ComparisonStatus.QUEUED))
            | ((i.kind == "reparse") & (i.started_at < dead_cutoff)),
        )
        .limit(SWEEP_LIMIT)
        .with_for_update(skip_locked=True)
    )
    return list(
        session.scalars(
            update(_ITEMS)
            .where(i.id.in_(lost.scalar_subquery()))
            .values(queued_at=now)
            .returning(i.id)
        )
    )
