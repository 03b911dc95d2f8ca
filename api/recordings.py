"""``/v1/recordings``: upload a C3D file, find recordings, download the original."""

from __future__ import annotations

import os
import re
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from typing import Annotated, Any, BinaryIO, Final

from fastapi import APIRouter, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import BaseModel

from api.deps import AppServices, ServicesDep, SessionDep, StoredText, TenantDep
from api.forms import MAX_PARTS
from api.idempotency import IdempotencyDep
from api.params import Cursor
from api.problems import MEDIA_TYPE
from api.uploads import ReceivedFile, ReceivedForm, receive_form
from services.c3d import C3DError, Recording
from services.db.models import RecordingRow
from services.erasure import delete_recording, delete_unreferenced
from services.errors import RecordingNotFound
from services.recordings import (
    RecordingMeta,
    get_recording,
    list_recordings,
    recording_by_sha256,
    store_upload,
)
from services.storage import original_key
from services.text import NUL_FREE_PATTERN

router = APIRouter(prefix="/v1/recordings", tags=["recordings"])

FILE_FIELD: Final = "file"
META_FIELDS: Final = frozenset({"subject", "session", "trial", "tags", "metadata"})
_CHUNK_BYTES: Final = 256 * 1024
_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}


class GapSummary(BaseModel):
    missing_share: float | None
    per_marker: list[dict[str, Any]]


class RecordingOut(BaseModel):
    id: uuid.UUID
    sha256: str
    size_bytes: int
    filename: str | None
    subject: str | None
    session: str | None
    trial: str | None
    tags: list[str]
    metadata: dict[str, Any]
    frames: int
    rate_hz: float
    units: str
    markers: list[str]
    gap_summary: GapSummary
    events: list[dict[str, Any]]
    warnings: list[str]
    reader: str
    reader_version: str
    created_at: datetime

    @classmethod
    def of(cls, row: RecordingRow) -> RecordingOut:
        return cls(
            id=row.id,
            sha256=row.sha256,
            size_bytes=row.size_bytes,
            filename=row.filename,
            subject=row.subject,
            session=row.session,
            trial=row.trial,
            tags=list(row.tags),
            metadata=dict(row.meta),
            frames=row.frames,
            rate_hz=row.rate_hz,
            units=row.units,
            markers=[str(label) for label in row.markers],
            gap_summary=GapSummary.model_validate(row.gap_summary),
            events=list(row.summary.get("events", [])),
            warnings=[str(w) for w in row.summary.get("warnings", [])],
            reader=row.reader,
            reader_version=row.reader_version,
            created_at=row.created_at,
        )


class RecordingPage(BaseModel):
    items: list[RecordingOut]
    next_cursor: str | None


_TEXT_FIELD: Final = {"type": "string", "maxLength": 200, "pattern": NUL_FREE_PATTERN}
_UPLOAD_FORM: Final = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": [FILE_FIELD],
                    "additionalProperties": False,
                    "properties": {
                        FILE_FIELD: {"type": "string", "format": "binary"},
                        "subject": _TEXT_FIELD,
                        "session": _TEXT_FIELD,
                        "trial": _TEXT_FIELD,
                        "tags": {
                            "type": "array",
                            "items": _TEXT_FIELD,
                            # Each repeated field is a part, and a form has at most
                            # MAX_PARTS: the file, three texts and metadata leave this.
                            "maxItems": MAX_PARTS - 5,
                            "description": "repeat the field, or separate tags with commas "
                            f"(at most {MAX_PARTS - 5} fields)",
                        },
                        "metadata": {
                            "type": "string",
                            "contentMediaType": "application/json",
                            "description": "a JSON object (nested at most 32 deep)",
                        },
                    },
                }
            }
        },
    }
}


def recording_meta(form: ReceivedForm) -> RecordingMeta:
    return RecordingMeta(
        subject=form.text("subject"),
        session=form.text("session"),
        trial=form.text("trial"),
        tags=tuple(form.tags()),
        metadata=form.json_object("metadata") or {},
    )


def store_received(
    services: AppServices, tenant_id: uuid.UUID, received: ReceivedFile, meta: RecordingMeta
) -> tuple[RecordingRow, bool]:
    """Parse and store one received file, committed. Blocking: call in a thread.

    Bytes the tenant uploaded before are answered from the database without a
    parse. Otherwise the file is parsed holding no database connection (a
    parse waits for one of the tenant's reader slots and may take seconds),
    then stored in a transaction of its own.
    """
    with services.session_factory() as session:
        existing = recording_by_sha256(
            session=session, tenant_id=tenant_id, sha256=received.upload.sha256
        )
        if existing is not None:
            return existing, False
    try:
        recording = services.sandboxes.for_tenant(tenant_id).read(received.upload.path)
    except C3DError as exc:
        # A reader's message may name the file it read: our temp file,
        # which is nothing the client should see.
        temp = str(received.upload.path)
        if temp in exc.message:
            shown = exc.message.replace(temp, received.filename or "the upload")
            raise type(exc)(shown) from None
        raise
    with services.session_factory() as session:
        row, created = store_upload(
            session=session,
            blobs=services.blobs,
            sandbox=_Parsed(recording),
            tenant_id=tenant_id,
            upload=received.upload,
            filename=received.filename,
            meta=meta,
        )
        session.commit()
        return row, created


@dataclass(frozen=True, slots=True)
class _Parsed:
    """The reader ``store_upload`` calls, once the file has been parsed outside its transaction."""

    recording: Recording

    def read(self, path: str | os.PathLike[str]) -> Recording:
        return self.recording


@router.post(
    "",
    status_code=201,
    response_model=RecordingOut,
    summary="Upload a C3D file",
    description="The body streams to storage within the size limit (413 past it). The file "
    "is read in the sandbox first: one it cannot read answers 422 with the reason, and "
    "nothing is stored. The same bytes uploaded again answer 200 with the existing "
    "recording.",
    responses={
        200: {"model": RecordingOut, "description": "these bytes were uploaded before"},
        413: _PROBLEM,
        422: _PROBLEM,
    },
    openapi_extra=_UPLOAD_FORM,
)
async def upload_recording(
    request: Request, services: ServicesDep, tenant_id: TenantDep, idempotency: IdempotencyDep
) -> JSONResponse:
    form = await receive_form(
        request, settings=services.settings, file_fields=(FILE_FIELD,), text_fields=META_FIELDS
    )
    try:
        meta = recording_meta(form)
        received = form.files[FILE_FIELD]
        # The file's hash and the form's fields, not the raw body: a retry of
        # the same upload comes with a new multipart boundary.
        replay = await idempotency.begin(
            {"sha256": received.upload.sha256, "filename": received.filename, **form.fields}
        )
        if replay is not None:
            return replay
        try:
            row, created = await run_in_threadpool(
                store_received, services, tenant_id, received, meta
            )
        except Exception:
            await idempotency.abandon()
            raise
    finally:
        form.discard()
    body = RecordingOut.of(row).model_dump(mode="json")
    return await idempotency.finish(
        JSONResponse(
            body,
            status_code=201 if created else 200,
            headers={"Location": f"/v1/recordings/{row.id}"},
        )
    )


@router.get("", response_model=RecordingPage, summary="List recordings, newest first")
def list_(
    session: SessionDep,
    tenant_id: TenantDep,
    subject: StoredText | None = None,
    session_name: Annotated[StoredText | None, Query(alias="session")] = None,
    tag: StoredText | None = None,
    sha256: Annotated[
        str | None, Query(pattern="^[0-9a-fA-F]{64}$", description="hex SHA-256 of the file")
    ] = None,
    cursor: Cursor = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> RecordingPage:
    page = list_recordings(
        session=session,
        tenant_id=tenant_id,
        subject=subject,
        session_name=session_name,
        tag=tag,
        sha256=sha256.lower() if sha256 else None,
        cursor=cursor,
        limit=limit,
    )
    return RecordingPage(
        items=[RecordingOut.of(row) for row in page.items], next_cursor=page.next_cursor
    )


def _found(session: SessionDep, tenant_id: uuid.UUID, recording_id: uuid.UUID) -> RecordingRow:
    row = get_recording(session=session, tenant_id=tenant_id, recording_id=recording_id)
    if row is None:
        raise RecordingNotFound(recording_id)
    return row


@router.get(
    "/{recording_id}",
    response_model=RecordingOut,
    summary="One recording",
    responses={404: _PROBLEM},
)
def get(recording_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep) -> RecordingOut:
    return RecordingOut.of(_found(session, tenant_id, recording_id))


def _chunks(blob: BinaryIO) -> Iterator[bytes]:
    with blob:
        while chunk := blob.read(_CHUNK_BYTES):
            yield chunk


@router.get(
    "/{recording_id}/file",
    summary="The original bytes as uploaded",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "the file"},
        404: _PROBLEM,
    },
)
def download(
    recording_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep, services: ServicesDep
) -> StreamingResponse:
    row = _found(session, tenant_id, recording_id)
    blob = services.blobs.open(original_key(row.sha256))
    filename = _safe_filename(row.filename) or f"{row.sha256}.c3d"
    return StreamingResponse(
        _chunks(blob),
        media_type="application/octet-stream",
        headers={
            "Content-Length": str(row.size_bytes),
            "Content-Disposition": f'attachment; filename="{filename}"',
            "ETag": f'"{row.sha256}"',
        },
    )


def _safe_filename(name: str | None) -> str | None:
    """The uploaded name reduced to characters safe in a quoted header value."""
    if not name:
        return None
    base = name.replace("\\", "/").rsplit("/", 1)[-1]
    cleaned = re.sub(r"[^A-Za-z0-9._ -]", "_", base).strip()
    return cleaned or None


@router.delete(
    "/{recording_id}",
    status_code=204,
    summary="Delete a recording: its row, its original and its parsed arrays",
    description="The original and the arrays are removed unless another recording (of any "
    "tenant) was made from the same bytes. Comparisons of the recording keep their numbers; "
    "they show `reference_deleted` / `candidate_deleted`. A comparison still queued fails "
    "with `recording_deleted`.",
    responses={404: _PROBLEM},
)
def delete(recording_id: uuid.UUID, services: ServicesDep, tenant_id: TenantDep) -> Response:
    with services.session_factory() as session:
        erased = delete_recording(session=session, tenant_id=tenant_id, recording_id=recording_id)
        if erased is None:
            raise RecordingNotFound(recording_id)
        session.commit()
        # After the commit: a rollback must not leave a row without its file.
        delete_unreferenced(session=session, blobs=services.blobs, keys=erased.blob_keys)
    return Response(status_code=204)
