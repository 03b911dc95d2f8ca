"""What a report is built from: a succeeded comparison, its result and its two recordings."""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy.orm import Session

from services.c3d.arrays import ArraysFormatError, recording_from_npz
from services.c3d.recording import Recording
from services.comparison_lifecycle import ComparisonStatus
from services.comparisons import get_comparison, get_current_result
from services.db.models import RecordingRow
from services.errors import ComparisonNotFound
from services.report.errors import ComparisonNotSucceeded
from services.results.legacy import read_result
from services.results.model import ComparisonResult
from services.storage.blobs import BlobNotFound, BlobStore


@dataclass(frozen=True, slots=True)
class RecordingInfo:
    """What the report's header says about one side; ``id`` None once deleted."""

    id: uuid.UUID | None
    filename: str | None = None
    subject: str | None = None
    session: str | None = None
    trial: str | None = None
    frames: int | None = None
    rate_hz: float | None = None
    arrays_key: str | None = None


@dataclass(frozen=True, slots=True)
class ReportInput:
    comparison_id: uuid.UUID
    created_at: datetime
    computed_at: datetime
    algorithm_version: str
    options: dict[str, Any]  # as requested (validated)
    result: ComparisonResult  # schema 1 results read into the current model
    stored_result: dict[str, Any]  # as stored: its curves are found from it
    reference: RecordingInfo
    candidate: RecordingInfo


def load_report_input(
    *, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> ReportInput:
    """The comparison's current result and its recordings' details.

    Raises ``ComparisonNotFound`` (unknown, or another tenant's) and
    ``ComparisonNotSucceeded`` (queued, running or failed: no result to show).
    """
    row = get_comparison(session=session, tenant_id=tenant_id, comparison_id=comparison_id)
    if row is None:
        raise ComparisonNotFound(comparison_id)
    current = None
    if row.status == ComparisonStatus.SUCCEEDED:
        current = get_current_result(
            session=session, tenant_id=tenant_id, comparison_id=comparison_id
        )
    if current is None:
        raise ComparisonNotSucceeded(comparison_id, row.status)
    return ReportInput(
        comparison_id=row.id,
        created_at=row.created_at,
        computed_at=current.computed_at,
        algorithm_version=current.algorithm_version,
        options=row.options,
        result=read_result(current.result),
        stored_result=current.result,
        reference=_recording_info(session, tenant_id, row.reference_id),
        candidate=_recording_info(session, tenant_id, row.candidate_id),
    )


def _recording_info(
    session: Session, tenant_id: uuid.UUID, recording_id: uuid.UUID | None
) -> RecordingInfo:
    if recording_id is None:
        return RecordingInfo(id=None)
    row = session.get(RecordingRow, recording_id)
    if row is None or row.tenant_id != tenant_id:
        return RecordingInfo(id=None)
    return RecordingInfo(
        id=row.id,
        filename=row.filename,
        subject=row.subject,
        session=row.session,
        trial=row.trial,
        frames=row.frames,
        rate_hz=row.rate_hz,
        arrays_key=row.arrays_key,
    )


def load_recording(blobs: BlobStore, info: RecordingInfo) -> tuple[Recording | None, str | None]:
    """The recording's parsed arrays, or None and why they cannot be drawn."""
    if info.id is None or info.arrays_key is None:
        return None, "was deleted"
    try:
        return recording_from_npz(blobs.read_bytes(info.arrays_key)), None
    except BlobNotFound:
        return None, "has no stored arrays"
    except ArraysFormatError as exc:
        return None, f"has arrays this version cannot read ({exc})"
