"""The batch sweep on a real PostgreSQL (each test rolled back): what the queue lost, and endings.

The clock is passed in, so "stuck for a minute" needs no waiting; the queue's
emptiness is passed in too.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from datetime import datetime, timedelta

import pytest
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, sessionmaker

from services.batches import BATCH_COMPLETED, BatchSweepLimits, create_compare_batch, sweep_batches
from services.db.models import DEFAULT_TENANT_ID, ComparisonRow, RecordingRow, utcnow
from services.db.models_batches import BatchItemRow, BatchRow
from services.db.models_webhooks import WebhookDeliveryRow, WebhookEndpointRow
from services.sweeper import SweepLimits, sweep_comparisons

pytestmark = pytest.mark.timeout(120)

LIMITS = BatchSweepLimits(stuck_after_s=30, running_deadline_s=310, max_attempts=3)


def _batch(session: Session, size: int) -> tuple[BatchRow, list[uuid.UUID]]:
    """A compare batch of ``size`` pairs of one recording with itself; its comparison ids."""
    recording = RecordingRow(
        tenant_id=DEFAULT_TENANT_ID, sha256=uuid.uuid4().hex * 2, size_bytes=1, filename=None,
        subject=None, session=None, trial=None, frames=1, rate_hz=100.0, units="mm",
        markers=["A"], gap_summary={}, summary={}, reader="test", reader_version="0",
        arrays_key="arrays/none",
    )  # fmt: skip
    session.add(recording)
    session.flush()
    created = create_compare_batch(
        session=session,
        tenant_id=DEFAULT_TENANT_ID,
        pairs=[(recording.id, recording.id)] * size,
        options=None,
        max_items=100,
    )
    session.commit()
    comparisons = list(
        session.scalars(
            select(BatchItemRow.comparison_id).where(BatchItemRow.batch_id == created.batch.id)
        )
    )
    return created.batch, [c for c in comparisons if c is not None]


def _sweep(
    factory: sessionmaker[Session],
    now: datetime,
    published: list[uuid.UUID],
    *,
    empty: bool = True,
) -> None:
    def publish(item_ids: Sequence[uuid.UUID]) -> None:
        published.extend(item_ids)

    sweep_batches(
        session_factory=factory,
        publish=publish,
        queue_is_empty=lambda: empty,
        limits=LIMITS,
        now=now,
    )


def _finish(session: Session, comparison_ids: list[uuid.UUID], status: str) -> None:
    """As run_comparison ends them, without the item: a worker died right after."""
    session.execute(
        update(ComparisonRow)
        .where(ComparisonRow.id.in_(comparison_ids))
        .values(status=status, finished_at=utcnow(), error_code="x" if status == "failed" else None)
    )
    session.commit()


def _completed_events(session: Session, batch: BatchRow) -> int:
    count = session.scalar(
        select(func.count())
        .select_from(WebhookDeliveryRow)
        .where(
            WebhookDeliveryRow.event_type == BATCH_COMPLETED,
            WebhookDeliveryRow.payload["data"]["batch_id"].astext == str(batch.id),
        )
    )
    return int(count or 0)


def test_lost_items_are_published_again_only_once_the_batch_queue_is_empty(
    session: Session, session_factory: sessionmaker[Session]
) -> None:
    batch, _ = _batch(session, 3)
    items = set(session.scalars(select(BatchItemRow.id).where(BatchItemRow.batch_id == batch.id)))
    published: list[uuid.UUID] = []
    later = utcnow() + timedelta(seconds=31)

    # Messages are still waiting: a long batch is slow, not lost.
    _sweep(session_factory, later, published, empty=False)
    assert items.isdisjoint(published)
    # Not stuck long enough yet.
    _sweep(session_factory, utcnow() + timedelta(seconds=5), published)
    assert items.isdisjoint(published)
    _sweep(session_factory, later, published)
    assert items <= set(published)
    # Published once per interval, not once per sweep.
    again = len(published)
    _sweep(session_factory, later + timedelta(seconds=1), published)
    assert len(published) == again


def test_the_comparison_sweeper_leaves_a_batchs_comparisons_to_the_batch_sweep(
    session: Session, session_factory: sessionmaker[Session]
) -> None:
    _, comparisons = _batch(session, 2)
    swept = sweep_comparisons(
        session_factory=session_factory,
        publish=lambda _: None,
        limits=SweepLimits(stuck_after_s=30, running_deadline_s=310, max_attempts=3),
        now=utcnow() + timedelta(seconds=60),
    )
    assert set(comparisons).isdisjoint(swept.republished)


def test_items_whose_comparison_ended_are_counted_and_the_batch_completes_once(
    session: Session, session_factory: sessionmaker[Session]
) -> None:
    session.add(
        WebhookEndpointRow(
            tenant_id=DEFAULT_TENANT_ID,
            url="https://example.org/hook",
            event_types=[BATCH_COMPLETED],
            secret="whsec_test",
            previous_secrets=[],
        )
    )
    batch, comparisons = _batch(session, 3)
    _finish(session, comparisons[:2], "succeeded")
    _sweep(session_factory, utcnow(), [])
    session.refresh(batch)
    assert (batch.remaining, batch.succeeded, batch.failed) == (1, 2, 0)
    assert batch.finished_at is None and _completed_events(session, batch) == 0

    _finish(session, comparisons[2:], "failed")
    _sweep(session_factory, utcnow(), [])
    _sweep(session_factory, utcnow(), [])
    session.refresh(batch)
    assert (batch.remaining, batch.succeeded, batch.failed) == (0, 2, 1)
    assert batch.finished_at is not None
    assert _completed_events(session, batch) == 1
    statuses = session.scalars(select(BatchItemRow.status).where(BatchItemRow.batch_id == batch.id))
    assert sorted(statuses) == ["failed", "succeeded", "succeeded"]
