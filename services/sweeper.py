"""Finding comparisons the queue lost, and ending those that keep killing workers.

The row is the source of truth; a Redis message is only a wake-up call. Two
things leave a row with no message that will ever run it:

* ``queued`` and never delivered: Redis was down when the API published, or
  lost the message. After ``stuck_after_s`` without starting (counted from its
  creation, or from the last re-publish) it is published again.
* ``running`` whose worker died: a whole worker killed leaves its message
  unacknowledged in Redis until the visibility timeout (an hour by default);
  a pool child killed has its message acknowledged (``task_reject_on_worker_lost``
  is off). No task can still run after the hard time limit, so a row started
  longer ago than that is put back to ``queued`` and published again, unless
  it has been started ``max_attempts`` times already: then it is a job that
  kills its workers, and it ends ``failed`` with ``too_many_attempts``.

The rows change in one committed transaction (``FOR UPDATE SKIP LOCKED``, so
two sweepers never take the same row); the messages go out after the commit.
A re-published comparison may meet a late duplicate of its old message: the
task is idempotent (``run_comparison`` checks the state and upserts).
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Final, cast

from sqlalchemy import Table, func, select, update
from sqlalchemy.orm import Session

from services.comparison_lifecycle import OPEN, ComparisonStatus, transitions
from services.comparison_lifecycle.transitions import TOO_MANY_ATTEMPTS
from services.db.models import ComparisonRow, utcnow
from services.db.models_batches import BatchItemRow

log = logging.getLogger(__name__)

__all__ = ["BATCH", "TOO_MANY_ATTEMPTS", "SweepLimits", "Swept", "sweep_comparisons"]
# Rows changed per sweep; the next sweep takes the rest.
BATCH: Final = 500

_COMPARISONS = cast(Table, ComparisonRow.__table__)
_BATCH_ITEMS = cast(Table, BatchItemRow.__table__)


@dataclass(frozen=True, slots=True)
class SweepLimits:
    stuck_after_s: float  # queued this long without a worker starting it: publish again
    running_deadline_s: float  # running this long: its worker is dead (past the hard limit)
    max_attempts: int


@dataclass(slots=True)
class Swept:
    republished: list[uuid.UUID] = field(default_factory=list)  # queued, published again
    recovered: list[uuid.UUID] = field(default_factory=list)  # running -> queued, published
    failed: list[uuid.UUID] = field(default_factory=list)  # ended as too_many_attempts
    unpublished: list[uuid.UUID] = field(default_factory=list)  # the broker refused them


def sweep_comparisons(
    *,
    session_factory: Callable[[], Session],
    publish: Callable[[uuid.UUID], None],
    limits: SweepLimits,
    now: datetime | None = None,
) -> Swept:
    """One sweep: change the rows (committed), then publish what must run again."""
    now = now or utcnow()
    swept = Swept()
    with session_factory() as session, session.begin():
        swept.failed = _end_hopeless(session, limits, now)
        swept.recovered = _requeue_dead(session, limits, now)
        swept.republished = _touch_stuck(session, limits, now)
    to_publish = [*swept.recovered, *swept.republished]
    for index, comparison_id in enumerate(to_publish):
        try:
            publish(comparison_id)
        except Exception as exc:
            # Redis is down: the rows stay queued, and a sweep after
            # stuck_after_s tries again.
            swept.unpublished = to_publish[index:]
            log.warning(
                "could not re-publish comparisons: %s",
                type(exc).__name__,
                extra={"count": len(swept.unpublished)},
            )
            break
    if swept.failed or to_publish:
        log.info(
            "sweep",
            extra={
                "republished": len(swept.republished),
                "recovered": len(swept.recovered),
                "failed": len(swept.failed),
                "unpublished": len(swept.unpublished),
            },
        )
    return swept


def _end_hopeless(session: Session, limits: SweepLimits, now: datetime) -> list[uuid.UUID]:
    """Running past the deadline, started max_attempts times: failed, for good."""
    return transitions.end_hopeless(
        session,
        started_before=now - timedelta(seconds=limits.running_deadline_s),
        max_attempts=limits.max_attempts,
        now=now,
        limit=BATCH,
    )


def _requeue_dead(session: Session, limits: SweepLimits, now: datetime) -> list[uuid.UUID]:
    """Running past the deadline with attempts left: queued again."""
    return transitions.requeue_dead(
        session,
        started_before=now - timedelta(seconds=limits.running_deadline_s),
        max_attempts=limits.max_attempts,
        now=now,
        limit=BATCH,
    )


def _touch_stuck(session: Session, limits: SweepLimits, now: datetime) -> list[uuid.UUID]:
    """Queued too long without a start: marked, to be published again (its status stays)."""
    c = _COMPARISONS.c
    cutoff = now - timedelta(seconds=limits.stuck_after_s)
    # A batch's comparisons wait their turn on the batch queue, often for
    # minutes: the batch sweep (services.batches.sweep) re-publishes those, there.
    in_open_batch = (
        select(_BATCH_ITEMS.c.id)
        .where(
            _BATCH_ITEMS.c.comparison_id == c.id,
            _BATCH_ITEMS.c.status.in_(OPEN),
        )
        .exists()
    )
    stuck = (
        select(c.id)
        .where(
            c.status == ComparisonStatus.QUEUED,
            func.coalesce(c.requeued_at, c.created_at) < cutoff,
            ~in_open_batch,
        )
        .limit(BATCH)
        .with_for_update(skip_locked=True)
    )
    statement = (
        update(_COMPARISONS)
        .where(c.id.in_(stuck.scalar_subquery()))
        .values(requeued_at=now)
        .returning(c.id)
    )
    return list(session.scalars(statement))
