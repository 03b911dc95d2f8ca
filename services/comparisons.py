"""Comparisons: requesting one, finding and listing them; running one (``comparison_runs``).

``run_comparison`` and ``ALGORITHM_VERSION`` are re-exported here: this module
is where the API and the worker find every operation on comparisons.
"""

from __future__ import annotations

import uuid
from typing import Any, Final

from sqlalchemy import or_, select
from sqlalchemy.orm import Session

from services.comparison_results import get_result
from services.comparison_runs import ALGORITHM_VERSION, INTERNAL_ERROR, run_comparison
from services.db.models import ComparisonResultRow, ComparisonRow, ComparisonStatus, RecordingRow
from services.errors import InvalidOptions, InvalidSort, RecordingNotFound
from services.options import parse_options, validate_options
from services.options_fit import option_problems, stored_recordings
from services.pagination import Page, SortKey, fetch_page

__all__ = [
    "ALGORITHM_VERSION",
    "INTERNAL_ERROR",
    "SORTS",
    "create_comparison",
    "get_comparison",
    "get_current_result",
    "list_comparisons",
    "run_comparison",
]


_SORTABLE: Final = {
    "created_at": ComparisonRow.created_at,
    "pearson": ComparisonRow.pearson,
    "mse": ComparisonRow.mse,
    "rmse": ComparisonRow.rmse,
    "coverage": ComparisonRow.coverage,
}
SORTS: Final = tuple(name for column in _SORTABLE for name in (column, f"-{column}"))


def create_comparison(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    reference_id: uuid.UUID,
    candidate_id: uuid.UUID,
    options: dict[str, Any] | None,
    callback_url: str | None,
) -> ComparisonRow:
    """A queued comparison of two of the tenant's recordings. Flushes, never commits.

    Raises ``InvalidOptions`` (naming the bad fields) and ``RecordingNotFound``.
    """
    validated = validate_options(options)
    found = stored_recordings(
        session=session, tenant_id=tenant_id, recording_ids=(reference_id, candidate_id)
    )
    for recording_id in (reference_id, candidate_id):
        if recording_id not in found:
            raise RecordingNotFound(recording_id)
    problems = option_problems(parse_options(validated), found[reference_id], found[candidate_id])
    if problems:
        raise InvalidOptions(problems)
    row = ComparisonRow(
        tenant_id=tenant_id,
        reference_id=reference_id,
        candidate_id=candidate_id,
        options=validated,
        options_schema_version=validated["schema_version"],
        status="queued",
        attempts=0,
        callback_url=callback_url,
    )
    session.add(row)
    session.flush()
    return row


def get_comparison(
    *, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> ComparisonRow | None:
    row = session.get(ComparisonRow, comparison_id)
    return row if row is not None and row.tenant_id == tenant_id else None


def get_current_result(
    *, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> ComparisonResultRow | None:
    """The result of the comparison's current algorithm version, if it has succeeded."""
    return get_result(
        session=session,
        tenant_id=tenant_id,
        comparison_id=comparison_id,
        algorithm_version=ComparisonRow.algorithm_version,
    )


def list_comparisons(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    recording_id: uuid.UUID | None = None,
    subject: str | None = None,
    status: ComparisonStatus | None = None,
    sort: str = "-created_at",
    cursor: str | None = None,
    limit: int = 50,
) -> Page[ComparisonRow]:
    """The tenant's comparisons matching every filter given, in ``sort`` order.

    ``sort`` is one of ``SORTS``: a pooled indicator or ``created_at``, with a
    leading ``-`` for descending. Comparisons without a value (not run yet,
    failed, r undefined) come last either way. ``recording_id`` and
    ``subject`` match the reference or the candidate.
    """
    key = _sort_key(sort)
    query = select(ComparisonRow).where(ComparisonRow.tenant_id == tenant_id)
    if recording_id is not None:
        query = query.where(
            or_(
                ComparisonRow.reference_id == recording_id,
                ComparisonRow.candidate_id == recording_id,
            )
        )
    if subject is not None:
        of_subject = select(RecordingRow.id).where(
            RecordingRow.tenant_id == tenant_id, RecordingRow.subject == subject
        )
        query = query.where(
            or_(
                ComparisonRow.reference_id.in_(of_subject),
                ComparisonRow.candidate_id.in_(of_subject),
            )
        )
    if status is not None:
        query = query.where(ComparisonRow.status == status)
    return fetch_page(
        session, query, key=key, id_column=ComparisonRow.id, cursor=cursor, limit=limit
    )


def _sort_key(sort: str) -> SortKey:
    name = sort.removeprefix("-")
    column = _SORTABLE.get(name)
    if column is None:
        raise InvalidSort(sort, SORTS)
    return SortKey(
        name=sort,
        column=column,
        descending=sort.startswith("-"),
        kind="time" if name == "created_at" else "number",
        nullable=name != "created_at",
    )
