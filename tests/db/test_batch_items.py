"""Running a batch's comparison item: a duplicate message never re-runs a live comparison."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import pytest
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from services.batches import run_batch_item
from services.batches.creating import create_compare_batch
from services.c3d import ReaderSandbox
from services.db.models import DEFAULT_TENANT_ID, ComparisonRow, RecordingRow, utcnow
from services.recordings import RecordingMeta, store_upload
from services.storage import LocalBlobStore
from tests.reading import WALKING, upload_of

REFERENCE = f"{WALKING}/Walking_Hybrid_1_3.c3d"
CANDIDATE = f"{WALKING}/Walking_Hybrid_1_4.c3d"
TIME_LIMIT_S = 600.0


def _stored(
    session: Session,
    blobs: LocalBlobStore,
    sandbox: ReaderSandbox,
    path: Path,
    uploads: Path,
) -> RecordingRow:
    row, _ = store_upload(
        session=session,
        blobs=blobs,
        sandbox=sandbox,
        tenant_id=DEFAULT_TENANT_ID,
        upload=upload_of(path, uploads),
        filename=None,
        meta=RecordingMeta(),
    )
    return row


@pytest.mark.parametrize(
    ("started_ago_s", "runs"),
    [(5.0, False), (TIME_LIMIT_S + 5.0, True)],
    ids=["live-run-left-alone", "outlived-run-taken-over"],
)
def test_a_running_items_comparison_is_taken_over_only_past_the_time_limit(
    session: Session,
    session_factory: sessionmaker[Session],
    blobs: LocalBlobStore,
    sandbox: ReaderSandbox,
    corpus: Path,
    tmp_path: Path,
    started_ago_s: float,
    runs: bool,
) -> None:
    reference = _stored(session, blobs, sandbox, corpus / REFERENCE, tmp_path / "uploads")
    candidate = _stored(session, blobs, sandbox, corpus / CANDIDATE, tmp_path / "uploads")
    created = create_compare_batch(
        session=session,
        tenant_id=DEFAULT_TENANT_ID,
        pairs=[(reference.id, candidate.id)],
        options=None,
        max_items=10,
    )
    (item_id,) = created.item_ids
    comparison = session.query(ComparisonRow).one()
    # As a first delivery leaves it: claimed (one attempt) and running.
    session.execute(
        update(ComparisonRow)
        .where(ComparisonRow.id == comparison.id)
        .values(
            status="running", attempts=1, started_at=utcnow() - timedelta(seconds=started_ago_s)
        )
    )
    session.flush()

    outcome = run_batch_item(
        session_factory=session_factory,
        blobs=blobs,
        reader=lambda: sandbox,
        item_id=item_id,
        running_stale_after_s=TIME_LIMIT_S,
    )

    session.refresh(comparison)
    if runs:
        assert (comparison.status, comparison.attempts) == ("succeeded", 2)
        assert outcome.status == "succeeded"
    else:
        # The live run keeps it: no second attempt, no result, the item still open.
        assert (comparison.status, comparison.attempts) == ("running", 1)
        assert comparison.finished_at is None and outcome.status == "queued"
