"""The sweeper and the idempotency keys, on a real PostgreSQL (each test rolled back).

The clock is passed in, so "stuck for a minute" needs no waiting.
"""

from __future__ import annotations

import uuid
from datetime import datetime, timedelta

import pytest
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from services import idempotency
from services.db.models import DEFAULT_TENANT_ID, ComparisonRow, RecordingRow, utcnow
from services.sweeper import TOO_MANY_ATTEMPTS, SweepLimits, sweep_comparisons

pytestmark = pytest.mark.timeout(120)

LIMITS = SweepLimits(stuck_after_s=30, running_deadline_s=310, max_attempts=3)


def _comparison(session: Session, **fields: object) -> ComparisonRow:
    recording = RecordingRow(
        tenant_id=DEFAULT_TENANT_ID, sha256=uuid.uuid4().hex * 2, size_bytes=1, filename=None,
        subject=None, session=None, trial=None, frames=1, rate_hz=100.0, units="mm",
        markers=[], gap_summary={}, summary={}, reader="test", reader_version="0",
        arrays_key="arrays/none",
    )  # fmt: skip
    session.add(recording)
    session.flush()
    row = ComparisonRow(
        tenant_id=DEFAULT_TENANT_ID, reference_id=recording.id, candidate_id=recording.id,
        options={}, options_schema_version=1, status="queued", attempts=0,
    )  # fmt: skip
    session.add(row)
    session.flush()
    session.execute(update(ComparisonRow).where(ComparisonRow.id == row.id).values(**fields))
    session.commit()
    return row


def _sweep(
    factory: sessionmaker[Session],
    now: datetime,
    published: list[uuid.UUID],
    only: set[uuid.UUID],
) -> list[uuid.UUID]:
    # The database is shared with other test modules, whose leftover queued
    # rows are swept too: look only at this test's own.
    swept = sweep_comparisons(
        session_factory=factory,
        publish=lambda i: published.append(i) if i in only else None,
        limits=LIMITS,
        now=now,
    )
    return [i for i in (*swept.recovered, *swept.republished) if i in only]


def test_a_comparison_queued_too_long_is_published_again_once_per_interval(
    session: Session, session_factory: sessionmaker[Session]
) -> None:
    now = utcnow()
    stuck = _comparison(session, created_at=now - timedelta(seconds=31))
    fresh = _comparison(session, created_at=now - timedelta(seconds=5))
    published: list[uuid.UUID] = []
    mine = {stuck.id, fresh.id}

    assert _sweep(session_factory, now, published, mine) == [stuck.id]
    assert published == [stuck.id]
    assert _sweep(session_factory, now + timedelta(seconds=1), published, mine) == []
    later = now + timedelta(seconds=31)
    assert sorted(_sweep(session_factory, later, published, mine)) == sorted([stuck.id, fresh.id])
    session.refresh(stuck)
    assert stuck.status == "queued" and stuck.requeued_at == now + timedelta(seconds=31)


def test_a_comparison_running_past_the_time_limit_is_queued_again_until_it_runs_out_of_attempts(
    session: Session, session_factory: sessionmaker[Session]
) -> None:
    now = utcnow()
    dead = _comparison(
        session, status="running", attempts=1, started_at=now - timedelta(seconds=311)
    )
    alive = _comparison(
        session, status="running", attempts=1, started_at=now - timedelta(seconds=60)
    )
    hopeless = _comparison(
        session, status="running", attempts=3, started_at=now - timedelta(seconds=311)
    )
    published: list[uuid.UUID] = []

    swept = sweep_comparisons(
        session_factory=session_factory, publish=published.append, limits=LIMITS, now=now
    )

    mine = {dead.id, alive.id, hopeless.id}
    recovered = [i for i in swept.recovered if i in mine]
    failed = [i for i in swept.failed if i in mine]
    assert (recovered, failed, [i for i in published if i in mine]) == (
        [dead.id],
        [hopeless.id],
        [dead.id],
    )
    for row in (dead, alive, hopeless):
        session.refresh(row)
    assert dead.status == "queued" and dead.attempts == 1
    assert alive.status == "running"
    assert hopeless.status == "failed" and hopeless.error_code == TOO_MANY_ATTEMPTS
    assert hopeless.error_message is not None and hopeless.error_message.startswith(
        "started 3 times"
    )


def test_rows_stay_queued_when_the_broker_refuses_and_are_tried_again_later(
    session: Session, session_factory: sessionmaker[Session]
) -> None:
    now = utcnow()
    rows = [_comparison(session, created_at=now - timedelta(seconds=40)) for _ in range(3)]

    def refuse(comparison_id: uuid.UUID) -> None:
        raise ConnectionError("redis is down")

    swept = sweep_comparisons(
        session_factory=session_factory, publish=refuse, limits=LIMITS, now=now
    )

    mine = {row.id for row in rows}
    assert sorted(i for i in swept.unpublished if i in mine) == sorted(mine)
    published: list[uuid.UUID] = []
    later = now + timedelta(seconds=31)
    assert sorted(_sweep(session_factory, later, published, mine)) == sorted(mine)


def test_an_idempotency_key_is_claimed_once_replayed_when_done_and_replaced_when_expired(
    session_factory: sessionmaker[Session],
) -> None:
    now = utcnow()
    claim = {
        "session_factory": session_factory, "tenant_id": DEFAULT_TENANT_ID, "key": "k1",
        "request_fingerprint": "POST /v1/comparisons sha256:1", "ttl_s": 60,
    }  # fmt: skip
    assert idempotency.claim(**claim, now=now) is None  # type: ignore[arg-type]
    with pytest.raises(idempotency.IdempotencyKeyInUse):
        idempotency.claim(**claim, now=now)  # type: ignore[arg-type]
    with pytest.raises(idempotency.IdempotencyKeyReused):
        idempotency.claim(**{**claim, "request_fingerprint": "other"}, now=now)  # type: ignore[arg-type]

    answer = idempotency.StoredResponse(202, {"id": "x"}, {"location": "/v1/comparisons/x"})
    idempotency.complete(
        session_factory=session_factory, tenant_id=DEFAULT_TENANT_ID, key="k1", response=answer
    )
    assert idempotency.claim(**claim, now=now) == answer  # type: ignore[arg-type]
    assert idempotency.claim(**claim, now=now + timedelta(seconds=61)) is None  # type: ignore[arg-type]
    idempotency.release(session_factory=session_factory, tenant_id=DEFAULT_TENANT_ID, key="k1")
    assert idempotency.claim(**claim, now=now) is None  # type: ignore[arg-type]
