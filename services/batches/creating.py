"""Creating a batch: every row in the caller's transaction, the item ids to publish after it."""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, cast

from sqlalchemy import Select, Table, case, func, insert, or_, select
from sqlalchemy.orm import Session

from services.batches.errors import BatchTooLarge, InvalidBatch
from services.batches.events import BATCH_COMPLETED, completed_event
from services.batches.selections import ComparisonSelection, RecordingSelection, plain
from services.c3d import ezc3d_backend, pyc3d_backend
from services.comparison_lifecycle import FINAL, transitions
from services.comparison_runs import ALGORITHM_VERSION
from services.db.models import ComparisonRow, RecordingRow, utcnow
from services.db.models_batches import BatchItemRow, BatchKind, BatchRow
from services.errors import FieldError
from services.options import parse_options, validate_options
from services.options_fit import option_problems, stored_recordings
from services.webhooks.events import enqueue_event

_COMPARISONS = cast(Table, ComparisonRow.__table__)


_ITEMS = cast(Table, BatchItemRow.__table__)


# How many bad pairs one 422 names: enough to fix a script, not a 10,000-line answer.
_MAX_ERRORS: Final = 20


@dataclass(frozen=True, slots=True)
class CreatedBatch:
    batch: BatchRow
    item_ids: list[uuid.UUID]  # to publish once the transaction is committed
    deliveries: int  # webhook deliveries enqueued (an empty batch completes at once)


def create_compare_batch(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    pairs: Sequence[tuple[uuid.UUID, uuid.UUID]],
    options: dict[str, Any] | None,
    max_items: int,
) -> CreatedBatch:
    """One queued comparison per pair, all with ``options``. Flushes, never commits.

    Validated as ``create_comparison`` validates one: ``InvalidOptions`` for the
    options themselves; ``InvalidBatch`` naming each pair whose recording is
    not the tenant's or to which the options cannot apply (``options_fit``);
    ``BatchTooLarge``.
    """
    if len(pairs) > max_items:
        raise BatchTooLarge(len(pairs), max_items, "pairs")
    validated = validate_options(options)
    parsed = parse_options(validated)
    wanted = {recording_id for pair in pairs for recording_id in pair}
    stored = stored_recordings(session=session, tenant_id=tenant_id, recording_ids=wanted)
    errors: list[FieldError] = []
    checked: dict[tuple[uuid.UUID, uuid.UUID], list[FieldError]] = {}
    for index, (reference_id, candidate_id) in enumerate(pairs):
        for name, recording_id in (("reference_id", reference_id), ("candidate_id", candidate_id)):
            if recording_id not in stored:
                errors.append(FieldError(f"pairs.{index}.{name}", f"no recording {recording_id}"))
        if reference_id in stored and candidate_id in stored:
            key = (reference_id, candidate_id)
            if key not in checked:  # pairs repeat; the check is per pair of recordings
                checked[key] = option_problems(parsed, stored[reference_id], stored[candidate_id])
            errors += [FieldError(f"pairs.{index}.{e.field}", e.message) for e in checked[key]]
        if len(errors) >= _MAX_ERRORS:
            break
    if errors:
        raise InvalidBatch(errors[:_MAX_ERRORS])

    now = utcnow()
    batch = _new_batch(session, tenant_id, "compare", {"options": validated}, len(pairs))
    rows = [
        transitions.queued_row(
            tenant_id=tenant_id,
            reference_id=reference_id,
            candidate_id=candidate_id,
            options=validated,
            callback_url=None,
            created_at=now,
        )
        for reference_id, candidate_id in pairs
    ]
    if rows:
        session.execute(insert(_COMPARISONS), rows)
    return _add_items(session, batch, "comparison", [row["id"] for row in rows])


def create_recompute_batch(
    *, session: Session, tenant_id: uuid.UUID, selection: ComparisonSelection, max_items: int
) -> CreatedBatch:
    """Queue the selected finished comparisons again. Flushes, never commits.

    Each goes back to ``queued`` (its pooled columns and current result stay
    until the new result replaces them as current; ``/results`` lists both).
    Comparisons still queued or running are left out: they will run anyway.
    Raises ``BatchTooLarge`` when more than ``max_items`` match.
    """
    c = _COMPARISONS.c
    query = _selected(select(c.id), tenant_id, selection)
    # Locked: a concurrent batch (or run) cannot take the same comparisons.
    locked = query.order_by(c.created_at, c.id).limit(max_items + 1)
    ids = list(session.scalars(locked.with_for_update(skip_locked=True)))
    if len(ids) > max_items:
        raise BatchTooLarge(_count(session, query), max_items, "the selection")
    batch = _new_batch(session, tenant_id, "recompute", {"selection": plain(selection)}, len(ids))
    if ids:
        transitions.reset(session, which=ids)
    return _add_items(session, batch, "comparison", ids)


def create_compare_batch_of_selection(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    selection: ComparisonSelection,
    options: dict[str, Any],
    max_items: int,
) -> CreatedBatch:
    """New comparisons, with ``options``, of the pairs the selected comparisons compared.

    What "compare these again, but with cycles" means: the options are part of
    a comparison, so the selected ones stay as they are and new ones are made
    beside them (one per selected comparison, in creation order).
    """
    c = _COMPARISONS.c
    query = _selected(select(c.reference_id, c.candidate_id), tenant_id, selection)
    # A comparison whose recording was deleted keeps its numbers, but no new
    # comparison can be made of its pair: it is not part of the selection.
    query = query.where(c.reference_id.is_not(None), c.candidate_id.is_not(None))
    found = session.execute(query.order_by(c.created_at, c.id).limit(max_items + 1)).all()
    if len(found) > max_items:
        raise BatchTooLarge(_count(session, query), max_items, "the selection")
    created = create_compare_batch(
        session=session,
        tenant_id=tenant_id,
        pairs=[(row.reference_id, row.candidate_id) for row in found],
        options=options,
        max_items=max_items,
    )
    created.batch.request = {**created.batch.request, "selection": plain(selection)}
    return created


def _selected(query: Select[Any], tenant_id: uuid.UUID, selection: ComparisonSelection) -> Any:
    """``query`` restricted to the tenant's finished comparisons that ``selection`` matches."""
    c = _COMPARISONS.c
    query = query.where(c.tenant_id == tenant_id, c.status.in_(FINAL))
    if selection.status is not None:
        query = query.where(c.status == selection.status)
    if selection.algorithm_version_not is not None:
        query = query.where(c.algorithm_version.is_distinct_from(selection.algorithm_version_not))
    if selection.older_than_current:
        query = query.where(c.algorithm_version.is_distinct_from(ALGORITHM_VERSION))
    for column, value in (
        (RecordingRow.subject, selection.subject),
        (RecordingRow.session, selection.session),
    ):
        if value is not None:
            matching = select(RecordingRow.id).where(
                RecordingRow.tenant_id == tenant_id, column == value
            )
            query = query.where(or_(c.reference_id.in_(matching), c.candidate_id.in_(matching)))
    return query


def create_reparse_batch(
    *, session: Session, tenant_id: uuid.UUID, selection: RecordingSelection, max_items: int
) -> CreatedBatch:
    """Queue the selected recordings to be parsed again. Flushes, never commits."""
    r = RecordingRow
    query = select(r.id).where(r.tenant_id == tenant_id)
    if selection.subject is not None:
        query = query.where(r.subject == selection.subject)
    if selection.session is not None:
        query = query.where(r.session == selection.session)
    if selection.reader_version_not is not None:
        query = query.where(r.reader_version != selection.reader_version_not)
    if selection.outdated:
        current = current_reader_versions()
        query = query.where(
            case(
                *((r.reader == reader, r.reader_version != v) for reader, v in current.items()),
                else_=True,
            )
        )
    ids = list(session.scalars(query.order_by(r.created_at, r.id).limit(max_items + 1)))
    if len(ids) > max_items:
        raise BatchTooLarge(_count(session, query), max_items, "the selection")
    batch = _new_batch(session, tenant_id, "reparse", {"reparse": plain(selection)}, len(ids))
    return _add_items(session, batch, "reparse", ids)


def current_reader_versions() -> dict[str, str]:
    """Each reader this build has, and its version: what a parse today would record."""
    return {
        ezc3d_backend.READER: ezc3d_backend.READER_VERSION,
        pyc3d_backend.READER: pyc3d_backend.READER_VERSION,
    }


def _new_batch(
    session: Session, tenant_id: uuid.UUID, kind: BatchKind, request: dict[str, Any], total: int
) -> BatchRow:
    batch = BatchRow(tenant_id=tenant_id, kind=kind, request=request, total=total, remaining=total)
    session.add(batch)
    session.flush()
    return batch


def _add_items(
    session: Session, batch: BatchRow, kind: str, targets: list[uuid.UUID]
) -> CreatedBatch:
    now = utcnow()
    column = "comparison_id" if kind == "comparison" else "recording_id"
    ids = [uuid.uuid4() for _ in targets]
    rows = [
        {"id": item_id, "batch_id": batch.id, "kind": kind, column: target, "queued_at": now}
        for item_id, target in zip(ids, targets, strict=True)
    ]
    if rows:
        session.execute(insert(_ITEMS), rows)
        return CreatedBatch(batch, ids, 0)
    # Nothing selected: complete already, and say so like any other batch.
    batch.finished_at = now
    session.flush()
    deliveries = enqueue_event(
        session=session,
        tenant_id=batch.tenant_id,
        event_type=BATCH_COMPLETED,
        payload=completed_event(batch),
    )
    return CreatedBatch(batch, [], deliveries)


def _count(session: Session, query: Select[Any]) -> int:
    return int(session.scalar(select(func.count()).select_from(query.subquery())) or 0)
