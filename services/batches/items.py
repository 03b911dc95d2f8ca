"""Running one batch item: a comparison, or a recording parsed again."""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import uuid
from collections.abc import Callable
from typing import Final, cast

from sqlalchemy import Table, insert, select, update
from sqlalchemy.orm import Session

from services.batches.ending import (
    ItemOutcome,
    end_comparison_item,
    end_in,
    end_item,
)
from services.batches.errors import BatchItemNotFound
from services.c3d.arrays import recording_to_npz
from services.c3d.errors import C3DError
from services.c3d.recording import Recording
from services.comparison_lifecycle import FINAL, OPEN, ComparisonStatus, transitions
from services.comparison_runs import SingleStatements, run_comparison
from services.db.models import ComparisonRow, RecordingRow, utcnow
from services.db.models_batches import BatchItemRow, BatchRow
from services.recording_cache import RecordingCache
from services.recordings import RecordingReader, arrays_key, parsed_fields
from services.storage.blobs import BlobStore, original_key

RECORDING_GONE: Final = "recording_not_found"


_ITEMS = cast(Table, BatchItemRow.__table__)


_BATCHES = cast(Table, BatchRow.__table__)


_COMPARISONS = cast(Table, ComparisonRow.__table__)


_RECORDINGS = cast(Table, RecordingRow.__table__)


def run_batch_item(
    *,
    session_factory: Callable[[], Session],
    blobs: BlobStore,
    reader: Callable[[], RecordingReader],
    item_id: uuid.UUID,
    public_url: str | None = None,
    single_statements: SingleStatements | None = None,
    run_sessions: Callable[[], Session] | None = None,
    recordings: RecordingCache | None = None,
    running_stale_after_s: float = 0.0,
) -> ItemOutcome:
    """Run one item (idempotent: an ended item is returned as it is).

    ``single_statements``, ``recordings`` and ``running_stale_after_s`` go to
    ``run_comparison``: the worker passes its task time limit, so a duplicate
    message (a redelivery while the first run is alive) leaves a running
    comparison to the run that has it. So does ``run_sessions`` (default
    ``session_factory``), as its ``session_factory``: the worker's run
    sessions commit asynchronously (``worker.app``), the item's own
    bookkeeping stays on ``session_factory``.

    ``reader`` gives the sandbox that parses for a reparse item (made on first
    use: most workers never parse). Exceptions other than a C3D reader's
    propagate, after the item is ended if its comparison ended.
    """
    with session_factory() as session:
        item = session.execute(
            select(_ITEMS.c.kind, _ITEMS.c.status, _ITEMS.c.comparison_id).where(
                _ITEMS.c.id == item_id
            )
        ).one_or_none()
    if item is None:
        raise BatchItemNotFound(item_id)
    kind, status, comparison_id = item
    if status in FINAL:
        return ItemOutcome(status)
    if kind == "reparse":
        return _reparse(session_factory, blobs, reader, item_id, public_url)
    assert comparison_id is not None
    try:
        deliveries = run_comparison(
            session_factory=run_sessions or session_factory,
            blobs=blobs,
            comparison_id=comparison_id,
            public_url=public_url,
            single_statements=single_statements,
            recordings=recordings,
            running_stale_after_s=running_stale_after_s,
        ).deliveries
    except Exception:
        # run_comparison recorded `failed` before raising an internal error:
        # end the item now rather than at the next sweep (which would, too).
        with contextlib.suppress(Exception):
            end_comparison_item(session_factory, comparison_id, public_url)
        raise
    ended, more = end_comparison_item(session_factory, comparison_id, public_url)
    return ItemOutcome(ended or status, deliveries + more)


def _reparse(
    session_factory: Callable[[], Session],
    blobs: BlobStore,
    reader: Callable[[], RecordingReader],
    item_id: uuid.UUID,
    public_url: str | None,
) -> ItemOutcome:
    i = _ITEMS.c
    with session_factory() as session, session.begin():
        claimed = session.execute(
            update(_ITEMS)
            .where(i.id == item_id, i.status.in_(OPEN))
            .values(status=ComparisonStatus.RUNNING, started_at=utcnow(), attempts=i.attempts + 1)
            .returning(i.recording_id, i.batch_id)
        ).one_or_none()
        if claimed is None:
            return ItemOutcome(
                session.scalar(select(i.status).where(i.id == item_id)) or ComparisonStatus.FAILED
            )
        recording_id, batch_id = claimed
        request = session.scalar(select(_BATCHES.c.request).where(_BATCHES.c.id == batch_id))
        recompute = bool((request or {}).get("reparse", {}).get("recompute"))
        sha256 = (
            None
            if recording_id is None
            else session.scalar(
                select(_RECORDINGS.c.sha256).where(_RECORDINGS.c.id == recording_id)
            )
        )
    if recording_id is None or sha256 is None:
        return end_item(session_factory, item_id, ComparisonStatus.FAILED, RECORDING_GONE,
                         "the recording was deleted", public_url)  # fmt: skip
    try:
        recording = _parse_original(blobs, reader(), sha256)
    except C3DError as exc:
        return end_item(
            session_factory, item_id, ComparisonStatus.FAILED, exc.code, exc.message, public_url
        )
    key = arrays_key(sha256, recording.info)
    if not blobs.exists(key):
        blobs.put_bytes(key, recording_to_npz(recording))
    with session_factory() as session, session.begin():
        # The row moves to the new arrays; the old blob stays for comparisons
        # that read it right now (the orphan collection takes it later).
        session.execute(
            update(_RECORDINGS)
            .where(_RECORDINGS.c.id == recording_id)
            .values(arrays_key=key, **parsed_fields(recording))
        )
        # Before this item ends: the batch's remaining never touches 0 while
        # the comparisons it adds are still to run.
        added = _add_comparisons_of(session, batch_id, recording_id) if recompute else []
        ended = end_in(session, item_id, ComparisonStatus.SUCCEEDED, None, None, public_url)
        return ItemOutcome(ended.status, ended.deliveries, tuple(added))


def _add_comparisons_of(
    session: Session, batch_id: uuid.UUID, recording_id: uuid.UUID
) -> list[uuid.UUID]:
    """Queue the recording's finished comparisons again, as new items of the batch; their ids.

    Same algorithm version, new arrays: each result is replaced (there is one
    per comparison and version). Comparisons queued or running are left alone:
    they load the arrays when they start, the new ones by now.
    """
    c = _COMPARISONS.c
    finished = (
        select(c.id)
        .where(
            (c.reference_id == recording_id) | (c.candidate_id == recording_id),
            c.status.in_(FINAL),
        )
        .with_for_update(skip_locked=True)
    )
    comparison_ids = transitions.reset(session, which=finished)
    if not comparison_ids:
        return []
    now = utcnow()
    item_ids = [uuid.uuid4() for _ in comparison_ids]
    session.execute(
        insert(_ITEMS),
        [
            {"id": item_id, "batch_id": batch_id, "kind": "comparison",
             "comparison_id": comparison_id, "queued_at": now}
            for item_id, comparison_id in zip(item_ids, comparison_ids, strict=True)
        ],
    )  # fmt: skip
    b = _BATCHES.c
    session.execute(
        update(_BATCHES)
        .where(b.id == batch_id)
        .values(total=b.total + len(item_ids), remaining=b.remaining + len(item_ids))
    )
    return item_ids


def _parse_original(blobs: BlobStore, reader: RecordingReader, sha256: str) -> Recording:
    """The original, copied to a temp file (the sandbox reads paths), parsed."""
    handle, path = tempfile.mkstemp(suffix=".c3d")
    try:
        with os.fdopen(handle, "wb") as out, blobs.open(original_key(sha256)) as source:
            shutil.copyfileobj(source, out)
        return reader.read(path)
    finally:
        os.unlink(path)
