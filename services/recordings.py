"""Recordings: storing an upload once per tenant, finding and listing them.

An upload is parsed before anything is written, so a file the reader refuses
leaves no blob and no row. The original is stored once per SHA-256 whatever
the tenant; each tenant that uploads it gets its own row.
"""

from __future__ import annotations

import math
import os
import re
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from services.c3d.arrays import recording_to_npz
from services.c3d.recording import FileInfo, Recording
from services.db.models import RecordingRow
from services.pagination import Page, SortKey, fetch_page
from services.storage.blobs import BlobStore, original_key
from services.storage.uploads import Upload

_NEWEST_FIRST: Final = SortKey(
    name="-created_at",
    column=RecordingRow.created_at,
    descending=True,
    kind="time",
    nullable=False,
)
_UNSAFE_IN_KEY: Final = re.compile(r"[^A-Za-z0-9_.-]")


class RecordingReader(Protocol):
    """What parses an upload: a ``ReaderSandbox`` (C3DError on a file it refuses)."""

    def read(self, path: str | os.PathLike[str]) -> Recording: ...


@dataclass(frozen=True, slots=True)
class RecordingMeta:
    """What the uploader says about a recording (the file says the rest)."""

    subject: str | None = None
    session: str | None = None
    trial: str | None = None
    tags: tuple[str, ...] = ()
    metadata: Mapping[str, Any] = field(default_factory=dict)


def store_upload(
    *,
    session: Session,
    blobs: BlobStore,
    sandbox: RecordingReader,
    tenant_id: uuid.UUID,
    upload: Upload,
    filename: str | None,
    meta: RecordingMeta,
) -> tuple[RecordingRow, bool]:
    """The tenant's recording of these bytes, and whether this call created it.

    Raises the reader's ``C3DError`` for a file it cannot read; nothing is
    written then. Flushes, never commits.
    """
    existing = _by_sha256(session, tenant_id, upload.sha256)
    if existing is not None:
        return existing, False

    recording = sandbox.read(upload.path)
    arrays = recording_to_npz(recording)
    keys = (original_key(upload.sha256), arrays_key(upload.sha256, recording.info))
    # Content-addressed: whoever wrote a key wrote these same bytes.
    if not blobs.exists(keys[0]):
        blobs.put_file(keys[0], upload.path)
    if not blobs.exists(keys[1]):
        blobs.put_bytes(keys[1], arrays)

    row = RecordingRow(
        tenant_id=tenant_id,
        sha256=upload.sha256,
        size_bytes=upload.size,
        filename=filename,
        subject=meta.subject,
        session=meta.session,
        trial=meta.trial,
        tags=list(meta.tags),
        meta=dict(meta.metadata),
        frames=recording.frames,
        rate_hz=float(recording.rate_hz),
        units=recording.units,
        markers=list(recording.labels),
        gap_summary=gap_summary(recording),
        summary=_finite(recording.summary()),
        reader=recording.info.reader,
        reader_version=recording.info.reader_version,
        arrays_key=keys[1],
    )
    try:
        # A savepoint: losing the race on (tenant_id, sha256) to a concurrent
        # upload of the same file must not abort the caller's transaction.
        with session.begin_nested():
            session.add(row)
    except IntegrityError:
        winner = _by_sha256(session, tenant_id, upload.sha256)
        if winner is None:
            raise
        return winner, False
    return row, True


def get_recording(
    *, session: Session, tenant_id: uuid.UUID, recording_id: uuid.UUID
) -> RecordingRow | None:
    row = session.get(RecordingRow, recording_id)
    return row if row is not None and row.tenant_id == tenant_id else None


def list_recordings(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    subject: str | None = None,
    session_name: str | None = None,
    tag: str | None = None,
    sha256: str | None = None,
    cursor: str | None = None,
    limit: int = 50,
) -> Page[RecordingRow]:
    """The tenant's recordings matching every filter given, newest first."""
    query = select(RecordingRow).where(RecordingRow.tenant_id == tenant_id)
    if subject is not None:
        query = query.where(RecordingRow.subject == subject)
    if session_name is not None:
        query = query.where(RecordingRow.session == session_name)
    if tag is not None:
        query = query.where(RecordingRow.tags.contains([tag]))
    if sha256 is not None:
        query = query.where(RecordingRow.sha256 == sha256)
    return fetch_page(
        session, query, key=_NEWEST_FIRST, id_column=RecordingRow.id, cursor=cursor, limit=limit
    )


def arrays_key(sha256: str, info: FileInfo) -> str:
    """Where the parsed arrays of a file live: per reader version, so a newer one derives anew."""
    reader = _UNSAFE_IN_KEY.sub("_", f"{info.reader}-{info.reader_version}")
    return f"arrays/{sha256}/{reader}.npz"


def parsed_fields(recording: Recording) -> dict[str, Any]:
    """The recording row's columns that come from parsing (a re-parse replaces these)."""
    return {
        "frames": recording.frames,
        "rate_hz": float(recording.rate_hz),
        "units": recording.units,
        "markers": list(recording.labels),
        "gap_summary": gap_summary(recording),
        "summary": _finite(recording.summary()),
        "reader": recording.info.reader,
        "reader_version": recording.info.reader_version,
    }


def gap_summary(recording: Recording) -> dict[str, Any]:
    """Missing frames per marker, and the share of (frame, marker) samples missing overall.

    ``missing_share`` is None for a recording without samples (no frames or no markers).
    """
    missing = recording.missing_per_marker()
    samples = recording.frames * recording.markers
    return {
        "missing_share": float(missing.sum()) / samples if samples else None,
        "per_marker": [
            {"label": label, "missing_frames": int(frames)}
            for label, frames in zip(recording.labels, missing, strict=True)
        ],
    }


def recording_by_sha256(
    *, session: Session, tenant_id: uuid.UUID, sha256: str
) -> RecordingRow | None:
    """The tenant's recording of the bytes hashing to ``sha256``, if it uploaded them."""
    return _by_sha256(session, tenant_id, sha256)


def _by_sha256(session: Session, tenant_id: uuid.UUID, sha256: str) -> RecordingRow | None:
    query = select(RecordingRow).where(
        RecordingRow.tenant_id == tenant_id, RecordingRow.sha256 == sha256
    )
    return session.scalars(query).one_or_none()


def _finite(value: Any) -> Any:
    """``value`` with every NaN or infinite float replaced by None: JSONB holds neither."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value
