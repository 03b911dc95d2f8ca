"""A run's success: one autocommit statement when nobody listens, a transaction with the
deliveries of its event when someone does (a callback_url, or an endpoint subscribed).

These tests commit for real (the autocommit statement is what they test), on the
run's PostgreSQL, each in a tenant of its own, which they delete afterwards.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psycopg
import pytest
from sqlalchemy import Engine, delete, func, select, text, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from services.c3d import ReaderSandbox, Recording, read_c3d
from services.comparison_lifecycle import transitions
from services.comparison_runs import SingleStatements
from services.comparisons import ALGORITHM_VERSION, create_comparison, run_comparison
from services.db.models import ComparisonResultRow, ComparisonRow, RecordingRow, TenantRow, utcnow
from services.db.models_webhooks import WebhookDeliveryRow, WebhookEndpointRow
from services.db.session import make_autocommit_connections, make_session_factory
from services.indicators import compare
from services.recording_cache import RecordingCache
from services.recordings import RecordingMeta, store_upload
from services.results.model import Headline
from services.storage import BlobStore, LocalBlobStore
from services.webhooks import AllowList, create_endpoint
from tests.reading import WALKING, upload_of

REFERENCE = f"{WALKING}/Walking_Hybrid_1_3.c3d"
CANDIDATE = f"{WALKING}/Walking_Hybrid_1_4.c3d"
LOOPBACK = AllowList.parse("127.0.0.1")
CALLBACK = "http://127.0.0.1:9/callback"


@dataclass(frozen=True)
class Tenant:
    id: uuid.UUID
    reference: RecordingRow
    candidate: RecordingRow
    blobs: LocalBlobStore
    sessions: sessionmaker[Session]  # transactions, committed for real
    statements: SingleStatements  # autocommit, as the worker's single_statements


# The worker's autocommit connections, and the autocommit sessions batch items use.
@pytest.fixture(params=["connections", "sessions"])
def tenant(
    request: pytest.FixtureRequest,
    engine: Engine,
    sandbox: ReaderSandbox,
    corpus: Path,
    tmp_path: Path,
) -> Iterator[Tenant]:
    sessions = make_session_factory(engine)
    blobs = LocalBlobStore(tmp_path / "blobs")
    with sessions() as session, session.begin():
        row = TenantRow(name=f"run-writes-{uuid.uuid4()}")
        session.add(row)
        session.flush()
        stored = [
            store_upload(
                session=session,
                blobs=blobs,
                sandbox=sandbox,
                tenant_id=row.id,
                upload=upload_of(corpus / path, tmp_path / "uploads"),
                filename=None,
                meta=RecordingMeta(),
            )[0]
            for path in (REFERENCE, CANDIDATE)
        ]
    yield Tenant(
        row.id,
        stored[0],
        stored[1],
        blobs,
        sessions,
        make_autocommit_connections(engine)
        if request.param == "connections"
        else make_session_factory(engine, autocommit=True),
    )
    with sessions() as session, session.begin():
        for table in (WebhookDeliveryRow, WebhookEndpointRow, ComparisonRow, RecordingRow):
            session.execute(delete(table).where(table.tenant_id == row.id))
        session.execute(delete(TenantRow).where(TenantRow.id == row.id))


def _queued(tenant: Tenant, callback_url: str | None = None) -> uuid.UUID:
    with tenant.sessions() as session, session.begin():
        return create_comparison(
            session=session,
            tenant_id=tenant.id,
            reference_id=tenant.reference.id,
            candidate_id=tenant.candidate.id,
            options=None,
            callback_url=callback_url,
        ).id


def _subscribe(tenant: Tenant, event_types: list[str], *, disabled: bool = False) -> uuid.UUID:
    with tenant.sessions() as session, session.begin():
        endpoint = create_endpoint(
            session=session,
            tenant_id=tenant.id,
            url="http://127.0.0.1:9/hook",
            event_types=event_types,
            allow=LOOPBACK,
        )
        if disabled:
            endpoint.disabled_at = utcnow()
        return endpoint.id


def _run(tenant: Tenant, comparison_id: uuid.UUID) -> int:
    outcome = run_comparison(
        session_factory=tenant.sessions,
        single_statements=tenant.statements,
        blobs=tenant.blobs,
        comparison_id=comparison_id,
    )
    assert outcome.status == "succeeded"
    return outcome.deliveries


def _deliveries(tenant: Tenant) -> list[WebhookDeliveryRow]:
    with tenant.sessions() as session:
        return list(
            session.scalars(
                select(WebhookDeliveryRow).where(WebhookDeliveryRow.tenant_id == tenant.id)
            )
        )


def _comparison(tenant: Tenant, comparison_id: uuid.UUID) -> ComparisonRow:
    with tenant.sessions() as session:
        row = session.get(ComparisonRow, comparison_id)
        assert row is not None
        return row


def _results(tenant: Tenant, comparison_id: uuid.UUID) -> list[ComparisonResultRow]:
    with tenant.sessions() as session:
        return list(
            session.scalars(
                select(ComparisonResultRow).where(
                    ComparisonResultRow.comparison_id == comparison_id
                )
            )
        )


def _expected(corpus: Path, sandbox: ReaderSandbox) -> Any:
    return compare(
        read_c3d(corpus / REFERENCE, sandbox=sandbox), read_c3d(corpus / CANDIDATE, sandbox=sandbox)
    )


def test_with_nobody_listening_the_success_commits_and_enqueues_nothing(
    tenant: Tenant, corpus: Path, sandbox: ReaderSandbox
) -> None:
    # Endpoints that do not listen: one for another event only, one disabled.
    _subscribe(tenant, ["comparison.failed"])
    _subscribe(tenant, ["comparison.succeeded"], disabled=True)
    comparison_id = _queued(tenant)

    assert _run(tenant, comparison_id) == 0

    row = _comparison(tenant, comparison_id)
    expected = _expected(corpus, sandbox)
    assert (row.status, row.attempts, row.algorithm_version) == ("succeeded", 1, ALGORITHM_VERSION)
    assert row.finished_at is not None and row.error_code is None
    assert (row.frames_compared, row.markers_compared) == (
        expected.frames_compared,
        expected.markers_compared,
    )
    assert row.pearson == pytest.approx(expected.pearson, rel=1e-11)
    (result,) = _results(tenant, comparison_id)
    assert (result.pearson, result.mse, result.rmse, result.coverage) == (
        row.pearson,
        row.mse,
        row.rmse,
        row.coverage,
    )
    assert result.result["indicators"]["pearson"] == row.pearson
    assert result.duration_ms > 0 and result.ezc3d_version and result.computed_at is not None
    assert _deliveries(tenant) == []


def test_a_callback_url_gets_its_event_enqueued_with_the_status(tenant: Tenant) -> None:
    comparison_id = _queued(tenant, callback_url=CALLBACK)

    assert _run(tenant, comparison_id) == 1

    (delivery,) = _deliveries(tenant)
    row = _comparison(tenant, comparison_id)
    assert row.status == "succeeded"
    assert (delivery.url, delivery.endpoint_id, delivery.event_type) == (
        CALLBACK,
        None,
        "comparison.succeeded",
    )
    assert delivery.payload["data"]["comparison_id"] == str(comparison_id)
    assert delivery.payload["data"]["indicators"]["pearson"] == row.pearson
    assert len(_results(tenant, comparison_id)) == 1


def test_a_subscribed_endpoint_and_the_callback_each_get_the_event(tenant: Tenant) -> None:
    endpoint_id = _subscribe(tenant, ["comparison.succeeded", "comparison.failed"])
    _subscribe(tenant, ["comparison.failed"])  # not this event
    comparison_id = _queued(tenant, callback_url=CALLBACK)

    assert _run(tenant, comparison_id) == 2

    deliveries = _deliveries(tenant)
    assert sorted((d.endpoint_id is None, d.url) for d in deliveries) == [
        (False, "http://127.0.0.1:9/hook"),
        (True, CALLBACK),
    ]
    assert {d.endpoint_id for d in deliveries} == {endpoint_id, None}
    assert {d.event_type for d in deliveries} == {"comparison.succeeded"}


def test_an_endpoint_alone_gets_the_event(tenant: Tenant) -> None:
    # Fails on a success that is always the one unguarded statement (no deliveries).
    endpoint_id = _subscribe(tenant, ["comparison.succeeded"])
    comparison_id = _queued(tenant)

    assert _run(tenant, comparison_id) == 1

    (delivery,) = _deliveries(tenant)
    assert delivery.endpoint_id == endpoint_id and delivery.status == "pending"
    assert _comparison(tenant, comparison_id).status == "succeeded"


def _pooled(pearson: float) -> Headline:
    return Headline(
        pearson=pearson, mse=1.0, rmse=1.0, coverage=1.0, frames_compared=3, markers_compared=2
    )


# A result of the row updated (none if none was), as the run's own upsert writes one.
_MARK_ROW: Any = """
INSERT INTO comparison_results (id, comparison_id, algorithm_version, result, coverage,
    frames_compared, markers_compared, ezc3d_version, numpy_version, duration_ms)
SELECT %(result_id)s::uuid, finished.id, %(mark)s::text, '{}'::json, 1, 3, 2, 'e', 'n', 1
FROM finished
"""


def _mark(mark: str) -> tuple[str, dict[str, Any]]:
    return _MARK_ROW, {"result_id": uuid.uuid4(), "mark": mark}


def _claimed(tenant: Tenant, comparison_id: uuid.UUID) -> None:
    with tenant.statements() as session, session.begin():
        assert transitions.claim(session, comparison_id) is not None


def test_the_guarded_statement_writes_nothing_when_someone_listens(tenant: Tenant) -> None:
    # Neither the status nor what goes with it: the transaction that follows writes
    # them with the deliveries, or a crash in between leaves the row as it was.
    heard = _queued(tenant, callback_url=CALLBACK)
    unheard = _queued(tenant)
    for comparison_id in (heard, unheard):
        _claimed(tenant, comparison_id)

    with tenant.statements() as session:
        done = {
            comparison_id: transitions.succeed_unheard(
                session,
                comparison_id,
                algorithm_version=ALGORITHM_VERSION,
                pooled=_pooled(0.5),
                then=_mark("written with the status"),
            )
            for comparison_id in (heard, unheard)
        }

    assert done == {heard: False, unheard: True}
    row = _comparison(tenant, heard)
    assert (row.status, row.pearson, row.finished_at) == ("running", None, None)
    assert _results(tenant, heard) == []
    row = _comparison(tenant, unheard)
    assert (row.status, row.pearson, row.algorithm_version) == ("succeeded", 0.5, ALGORITHM_VERSION)
    assert [r.algorithm_version for r in _results(tenant, unheard)] == ["written with the status"]


def test_a_subscription_committed_before_the_success_stops_the_guarded_statement(
    tenant: Tenant,
) -> None:
    comparison_id = _queued(tenant)
    _claimed(tenant, comparison_id)
    _subscribe(tenant, ["comparison.succeeded"])

    with tenant.statements() as session:
        done = transitions.succeed_unheard(
            session,
            comparison_id,
            algorithm_version=ALGORITHM_VERSION,
            pooled=_pooled(0.5),
            then=_mark("x"),
        )
    assert done is False
    # ... and the transaction that follows says it is listened to (its deliveries follow).
    with tenant.sessions() as session, session.begin():
        finished = transitions.succeed(
            session, comparison_id, algorithm_version=ALGORITHM_VERSION, pooled=_pooled(0.5)
        )
    assert finished.listened


def test_a_deleted_comparison_takes_the_transaction_which_finds_nothing(tenant: Tenant) -> None:
    comparison_id = _queued(tenant)
    with tenant.sessions() as session, session.begin():
        session.execute(delete(ComparisonRow).where(ComparisonRow.id == comparison_id))
    with tenant.statements() as session:
        assert not transitions.succeed_unheard(
            session,
            comparison_id,
            algorithm_version=ALGORITHM_VERSION,
            pooled=_pooled(0.5),
            then=_mark("x"),
        )
    with tenant.sessions() as session:
        count = session.scalar(
            select(func.count()).select_from(ComparisonRow).where(ComparisonRow.id == comparison_id)
        )
    assert count == 0


def test_a_rerun_with_nobody_listening_replaces_the_result(tenant: Tenant) -> None:
    comparison_id = _queued(tenant)
    assert _run(tenant, comparison_id) == 0
    (first,) = _results(tenant, comparison_id)
    # As the sweeper leaves a row whose worker died after its success was lost.
    with tenant.sessions() as session, session.begin():
        session.execute(
            update(ComparisonRow)
            .where(ComparisonRow.id == comparison_id)
            .values(status="queued", pearson=None)
        )

    assert _run(tenant, comparison_id) == 0

    (second,) = _results(tenant, comparison_id)
    row = _comparison(tenant, comparison_id)
    assert (row.status, row.attempts) == ("succeeded", 2)
    # One row, keyed by (comparison, algorithm version): the same id, the rerun's numbers.
    assert second.id == first.id and second.computed_at > first.computed_at
    assert row.pearson == first.pearson == second.pearson


class _LockingAfterTheClaim(RecordingCache):
    """Arrays as usual; before the first, the comparison's row is locked elsewhere."""

    def __init__(self, lock: Callable[[], None]) -> None:
        super().__init__(budget_bytes=0)
        self._before_first: Callable[[], None] | None = lock

    def load(self, blobs: BlobStore, key: str) -> Recording:
        if self._before_first is not None:
            self._before_first, lock = None, self._before_first
            lock()
        return super().load(blobs, key)


def test_a_connection_lost_in_the_success_leaves_the_comparison_for_the_sweeper(
    tenant: Tenant, engine: Engine
) -> None:
    # The success's statement waits for a row lock taken after the claim; its
    # backend is terminated meanwhile (as a PostgreSQL restart would): not the
    # comparison's fault, so it stays running (the sweeper requeues it), never
    # failed with internal_error.
    comparison_id = _queued(tenant)
    locker = engine.connect()
    holding = locker.begin()

    def lock() -> None:
        locker.execute(
            text("SELECT 1 FROM comparisons WHERE id = :id FOR UPDATE"), {"id": comparison_id}
        )

    raised: list[BaseException] = []

    def run() -> None:
        try:
            run_comparison(
                session_factory=tenant.sessions,
                single_statements=tenant.statements,
                blobs=tenant.blobs,
                comparison_id=comparison_id,
                recordings=_LockingAfterTheClaim(lock),
            )
        except BaseException as exc:
            raised.append(exc)

    runner = threading.Thread(target=run)
    runner.start()
    try:
        # Autocommit: in a transaction pg_stat_activity would stay as first read.
        with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as watcher:
            deadline = time.monotonic() + 30.0
            waiting = None
            while waiting is None and time.monotonic() < deadline and runner.is_alive():
                waiting = watcher.execute(
                    text(
                        "SELECT pid FROM pg_stat_activity WHERE wait_event_type = 'Lock' "
                        "AND query LIKE '%%comparisons%%' AND pid <> pg_backend_pid()"
                    )
                ).scalar()
                time.sleep(0.01)
            assert waiting is not None, f"the success never waited for the lock: {raised}"
            watcher.execute(text("SELECT pg_terminate_backend(:pid)"), {"pid": waiting})
    finally:
        holding.rollback()
        locker.close()
        runner.join(60.0)
    (error,) = raised
    assert isinstance(error, psycopg.OperationalError | OperationalError), error
    row = _comparison(tenant, comparison_id)
    assert (row.status, row.attempts, row.error_code) == ("running", 1, None)
    assert _results(tenant, comparison_id) == []
