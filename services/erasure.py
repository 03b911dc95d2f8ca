"""Deleting recordings (one, or all of a subject) and collecting blobs nobody refers to.

Originals and parsed arrays are content-addressed and shared: a blob goes
only when no recording of any tenant refers to it any more. Rows are deleted
in the caller's transaction; blobs only after it has committed
(``delete_unreferenced``), so a rollback never leaves a row without its file.

Comparisons outlive their recordings: the database sets their
``reference_id``/``candidate_id`` to NULL (ON DELETE SET NULL) and their
numbers stay. A comparison still queued cannot run any more and is failed.

Erasing a subject also removes the name from everything else the tenant
could have typed it into: as a whole value it is dropped (a tag, a metadata
value, a batch's selection); inside a longer string, or where dropping it
would change what a stored document means (comparison options, the results
and webhook payloads that echo them, error messages, file names), each
occurrence is replaced by ``REDACTED``. Other subjects' files are not
searched: a name typed into the bytes of a C3D file is the file's content.
"""

from __future__ import annotations

import re
import time
import uuid
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Final, Protocol

from sqlalchemy import Select, Text, cast, delete, or_, select
from sqlalchemy.orm import InstrumentedAttribute, Session
from sqlalchemy.sql import ColumnElement

from services.comparison_lifecycle import transitions
from services.db.models import ComparisonResultRow, ComparisonRow, RecordingRow
from services.db.models_batches import BatchItemRow, BatchRow
from services.db.models_idempotency import IdempotencyKeyRow
from services.db.models_webhooks import WebhookAttemptRow, WebhookDeliveryRow
from services.results.curves import CURVES_PREFIX
from services.storage.blobs import BlobStore, original_key

RECORDING_DELETED: Final = "recording_deleted"
REDACTED: Final = "[erased]"
# A blob younger than this may belong to an upload whose row is not committed yet.
ORPHAN_MIN_AGE_S: Final = 3600.0


class ListableBlobStore(BlobStore, Protocol):
    def iter_blobs(self) -> Iterator[tuple[str, float]]:
        """Every key with its modification time (epoch seconds)."""
        ...


@dataclass(frozen=True, slots=True)
class Erased:
    """What a deletion removed from the database, and the blobs it may have orphaned."""

    recordings: int
    blob_keys: frozenset[str]


def delete_recording(
    *, session: Session, tenant_id: uuid.UUID, recording_id: uuid.UUID
) -> Erased | None:
    """Delete the tenant's recording; None if it has none with this id. Flushes, never commits."""
    erased = _delete_where(
        session, RecordingRow.tenant_id == tenant_id, RecordingRow.id == recording_id
    )
    return erased if erased.recordings else None


def erase_subject(*, session: Session, tenant_id: uuid.UUID, subject: str) -> Erased:
    """Delete every recording of the subject, and the name from the tenant's other recordings.

    The name may also appear in another recording's tags or as a value of its
    metadata (say ``{"coach": "anna"}``): those entries are removed too.
    Flushes, never commits.
    """
    erased = _delete_where(
        session, RecordingRow.tenant_id == tenant_id, RecordingRow.subject == subject
    )
    # A coarse text match first, the exact one in Python (_without, _redacted).
    others = session.scalars(
        select(RecordingRow).where(
            RecordingRow.tenant_id == tenant_id,
            or_(
                _mentions(RecordingRow.tags, subject),
                cast(RecordingRow.meta, Text).contains(subject, autoescape=True),
                *(_mentions(column, subject) for column in _RECORDING_TEXT),
            ),
        )
    )
    for row in others:
        row.tags = [_redacted_text(tag, subject) for tag in row.tags if tag != subject]
        row.meta = _without(row.meta, subject)
        for column in _RECORDING_TEXT:
            setattr(row, column.key, _redacted(getattr(row, column.key), subject))
    # A batch keeps the selection it was asked for, which may name the subject.
    batches = session.scalars(
        select(BatchRow).where(
            BatchRow.tenant_id == tenant_id,
            cast(BatchRow.request, Text).contains(subject, autoescape=True),
        )
    )
    for batch in batches:
        batch.request = _without(batch.request, subject)
    _redact_comparisons(session, tenant_id, subject)
    # Stored answers kept for Idempotency-Key replays echo the uploaded
    # recording, subject included: forget those that mention the name.
    session.execute(
        delete(IdempotencyKeyRow).where(
            IdempotencyKeyRow.tenant_id == tenant_id,
            or_(
                cast(IdempotencyKeyRow.response_body, Text).contains(subject, autoescape=True),
                cast(IdempotencyKeyRow.headers, Text).contains(subject, autoescape=True),
            ),
        )
    )
    session.flush()
    return erased


# Text columns of a recording that the uploader typed (the subject column is
# the erased one itself: those rows are deleted).
_RECORDING_TEXT: Final = (RecordingRow.filename, RecordingRow.session, RecordingRow.trial)


def _mentions(column: Any, subject: str) -> ColumnElement[bool]:
    return cast(column, Text).contains(subject, autoescape=True)


def _redact_comparisons(session: Session, tenant_id: uuid.UUID, subject: str) -> None:
    """The name out of comparisons' options, results, errors, callbacks and their webhooks.

    Options are redacted in place rather than dropped: a missing field would
    read back as its default, which is not what was asked for.
    """
    delivery_of_tenant = WebhookDeliveryRow.tenant_id == tenant_id
    typed: tuple[tuple[Select[Any], tuple[InstrumentedAttribute[Any], ...]], ...] = (
        (
            select(ComparisonRow).where(ComparisonRow.tenant_id == tenant_id),
            (ComparisonRow.options, ComparisonRow.error_message, ComparisonRow.callback_url),
        ),
        (
            select(ComparisonResultRow)
            .join(ComparisonRow, ComparisonRow.id == ComparisonResultRow.comparison_id)
            .where(ComparisonRow.tenant_id == tenant_id),
            (ComparisonResultRow.result,),
        ),
        (
            select(BatchItemRow)
            .join(BatchRow, BatchRow.id == BatchItemRow.batch_id)
            .where(BatchRow.tenant_id == tenant_id),
            (BatchItemRow.error_message,),
        ),
        (
            select(WebhookDeliveryRow).where(delivery_of_tenant),
            (WebhookDeliveryRow.payload, WebhookDeliveryRow.url),
        ),
        (
            select(WebhookAttemptRow)
            .join(WebhookDeliveryRow, WebhookDeliveryRow.id == WebhookAttemptRow.delivery_id)
            .where(delivery_of_tenant),
            (WebhookAttemptRow.error,),
        ),
    )
    for rows, columns in typed:
        mentioning = rows.where(or_(*(_mentions(column, subject) for column in columns)))
        for row in session.scalars(mentioning):
            for column in columns:
                setattr(row, column.key, _redacted(getattr(row, column.key), subject))


def delete_unreferenced(*, session: Session, blobs: BlobStore, keys: Iterable[str]) -> list[str]:
    """Delete those of ``keys`` that no recording refers to; the keys deleted.

    Call after the deleting transaction has committed.
    """
    candidates = set(keys)
    gone = sorted(candidates - _referenced(session, candidates))
    for key in gone:
        blobs.delete(key)
    return gone


def collect_orphans(
    blobs: ListableBlobStore, session: Session, *, min_age_s: float = ORPHAN_MIN_AGE_S
) -> list[str]:
    """Delete every blob no recording refers to (and older than ``min_age_s``); the keys.

    What a crash between a commit and ``delete_unreferenced`` leaves behind,
    or an upload whose row never made it. Young blobs are spared: an upload
    writes its blobs before its row commits.
    """
    cutoff = time.time() - min_age_s
    # A comparison's curves belong to its result, not to a recording: never orphans.
    old = {
        key
        for key, modified in blobs.iter_blobs()
        if modified <= cutoff and not key.startswith(CURVES_PREFIX)
    }
    gone = sorted(old - _referenced(session, old))
    for key in gone:
        blobs.delete(key)
    return gone


def _delete_where(session: Session, *conditions: ColumnElement[bool]) -> Erased:
    doomed = session.execute(
        select(RecordingRow.id, RecordingRow.sha256, RecordingRow.arrays_key)
        .where(*conditions)
        .with_for_update()
    ).all()
    if not doomed:
        return Erased(recordings=0, blob_keys=frozenset())
    ids = [row.id for row in doomed]
    # A queued comparison of a deleted recording could never be claimed.
    transitions.fail_queued(
        session,
        of_recordings=ids,
        code=RECORDING_DELETED,
        message="a recording of this comparison was deleted before it ran",
    )
    session.execute(delete(RecordingRow).where(RecordingRow.id.in_(ids)))
    session.flush()
    keys = {original_key(row.sha256) for row in doomed} | {row.arrays_key for row in doomed}
    return Erased(recordings=len(ids), blob_keys=frozenset(keys))


def _referenced(session: Session, keys: set[str]) -> set[str]:
    """Those of ``keys`` some recording (of any tenant) still refers to."""
    if not keys:
        return set()
    shas = {key.rsplit("/", 1)[-1] for key in keys if key.startswith("originals/")}
    referenced = set(
        session.scalars(select(RecordingRow.arrays_key).where(RecordingRow.arrays_key.in_(keys)))
    )
    if shas:
        found = session.scalars(
            select(RecordingRow.sha256).where(RecordingRow.sha256.in_(shas)).distinct()
        )
        referenced |= {original_key(sha) for sha in found}
    return referenced


def _without(value: Any, name: str) -> Any:
    """``value`` without ``name``: entries equal to it or keyed by it go (at any depth),
    and it is redacted inside every other string, keys included (a metadata
    document is the tenant's own text throughout)."""
    if isinstance(value, dict):
        return {
            _redacted_text(k, name): _without(v, name)
            for k, v in value.items()
            if v != name and k != name
        }
    if isinstance(value, list):
        return [_without(v, name) for v in value if v != name]
    return _redacted(value, name)


# Values the service writes into options, results and payloads, never the
# tenant: their strings are vocabulary ("mode": "none", a reason code), and
# erasing a subject called "none" must not rewrite the document's structure.
_STRUCTURAL: Final = frozenset(
    {
        "mode", "source", "axis", "axis_mode", "pairing", "test", "reason", "by",
        "marker_chosen", "translation", "algorithm_version", "type", "status",
        "code", "timing_unit", "catch_side", "model_points", "undefined",
    }
)  # fmt: skip


def _redacted(value: Any, name: str) -> Any:
    """``value`` with every whole-word occurrence of ``name`` in the strings the tenant
    could have typed replaced: a document's keys and its vocabulary (``_STRUCTURAL``)
    are the service's, and stay as they are."""
    if isinstance(value, str):
        return _redacted_text(value, name)
    if isinstance(value, dict):
        return {k: v if k in _STRUCTURAL else _redacted(v, name) for k, v in value.items()}
    if isinstance(value, list):
        return [_redacted(v, name) for v in value]
    return value


def _redacted_text(text: str, name: str) -> str:
    """``text`` with ``name`` replaced where it stands as a word (not inside a longer one:
    erasing "Ann" leaves "Annotation" alone, and "a" leaves "axis")."""
    if name not in text:
        return text
    pattern = rf"(?<![0-9A-Za-z]){re.escape(name)}(?![0-9A-Za-z])"
    return re.sub(pattern, REDACTED, text)
