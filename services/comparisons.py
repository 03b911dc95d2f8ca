"""Comparisons: requesting one, finding and listing them; running one (``comparison_runs``).

``run_comparison`` and ``ALGORITHM_VERSION`` are re-exported here: this module
is where the API and the worker find every operation on comparisons.
"""

from __future__ import annotations

import functools
import uuid
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Final, NamedTuple, cast

from psycopg import AsyncConnection
from psycopg.types.json import Jsonb
from sqlalchemy import Table, func, insert, literal, or_, select
from sqlalchemy.orm import Session, make_transient_to_detached

from services.comparison_lifecycle import ComparisonStatus, transitions
from services.comparison_results import get_result
from services.comparison_runs import ALGORITHM_VERSION, INTERNAL_ERROR, run_comparison
from services.db.models import ComparisonResultRow, ComparisonRow, RecordingRow
from services.errors import InvalidOptions, InvalidSort, RecordingNotFound
from services.options import ComparisonOptionsV2, parse_options, validate_options
from services.options_fit import (
    StoredRecording,
    needs_recordings,
    option_problems,
    stored_recordings,
)
from services.pagination import Page, SortKey, fetch_page

__all__ = [
    "ALGORITHM_VERSION",
    "INTERNAL_ERROR",
    "SORTS",
    "ComparisonStatus",
    "StoredComparison",
    "create_comparison",
    "create_comparison_now",
    "get_comparison",
    "get_current_result",
    "list_comparisons",
    "read_stored_comparison",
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

_COMPARISONS = cast(Table, ComparisonRow.__table__)
_RECORDINGS = cast(Table, RecordingRow.__table__)
_COLUMN_KEYS: Final = tuple(column.key for column in _COMPARISONS.c)


class ComparisonColumns(NamedTuple):
    """A comparison's columns, read or inserted without the ORM (a poll, a POST's answer)."""

    id: uuid.UUID
    tenant_id: uuid.UUID
    reference_id: uuid.UUID | None  # None: the recording was deleted
    candidate_id: uuid.UUID | None
    options: dict[str, Any]
    options_schema_version: int
    status: str
    callback_url: str | None
    attempts: int
    error_code: str | None
    error_message: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    requeued_at: datetime | None
    algorithm_version: str | None
    pearson: float | None
    mse: float | None
    rmse: float | None
    coverage: float | None
    frames_compared: int | None
    markers_compared: int | None


# One definition of the row, two spellings: a column added to the table and not here
# (or the other way round) fails at import, not in a poll.
if ComparisonColumns._fields != _COLUMN_KEYS:
    raise RuntimeError(f"ComparisonColumns {ComparisonColumns._fields} != table {_COLUMN_KEYS}")


@dataclass(frozen=True, slots=True)
class StoredComparison:
    """A comparison's columns, and its current result as the JSON text PostgreSQL stores.

    ``result_json`` is ``None`` unless the comparison succeeded. It is the
    result as it was stored (its own ``schema_version``), never parsed here:
    a poll sends it on as it is.
    """

    row: ComparisonColumns
    result_json: str | None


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
    validated, parsed, check = _validated(options)
    pair = {reference_id, candidate_id}
    if check:
        found = stored_recordings(session=session, tenant_id=tenant_id, recording_ids=pair)
        _check_fit(parsed, found, reference_id, candidate_id)
    values = transitions.queued_row(
        tenant_id=tenant_id,
        reference_id=reference_id,
        candidate_id=candidate_id,
        options=validated,
        callback_url=callback_url,
    )
    owned = (
        select(func.count())
        .select_from(_RECORDINGS)
        .where(_RECORDINGS.c.tenant_id == tenant_id, _RECORDINGS.c.id.in_(pair))
        .scalar_subquery()
    )
    columns = list(values)
    statement = insert(_COMPARISONS).from_select(
        columns,
        select(*(literal(values[name], _COMPARISONS.c[name].type) for name in columns)).where(
            owned == len(pair)
        ),
    )
    session.flush()  # a Core statement does not autoflush: recordings added in this session
    if session.execute(statement.returning(_COMPARISONS.c.id)).first() is None:
        known = stored_recordings(session=session, tenant_id=tenant_id, recording_ids=pair)
        raise RecordingNotFound(next(r for r in (reference_id, candidate_id) if r not in known))
    # The row as inserted, persistent in the session without loading it again.
    row = _as_inserted(values)
    make_transient_to_detached(row)
    session.add(row)
    return row


# What create_comparison's INSERT ... SELECT sends, for an asyncio connection.
_INSERT_IF_OWNED: Final = """
INSERT INTO comparisons (id, tenant_id, reference_id, candidate_id, options,
    options_schema_version, status, attempts, callback_url, created_at)
SELECT %(id)s, %(tenant_id)s, %(reference_id)s, %(candidate_id)s, %(options)s,
    %(options_schema_version)s, %(status)s, %(attempts)s, %(callback_url)s, %(created_at)s
WHERE (SELECT count(*) FROM recordings WHERE tenant_id = %(tenant_id)s AND id = ANY(%(pair)s))
    = %(owned)s
"""
_STORED: Final = (
    "SELECT id, markers, frames, rate_hz FROM recordings WHERE tenant_id = %s AND id = ANY(%s)"
)


async def create_comparison_now(
    *,
    connection: AsyncConnection[Any],
    tenant_id: uuid.UUID,
    reference_id: uuid.UUID,
    candidate_id: uuid.UUID,
    options: dict[str, Any] | None,
    callback_url: str | None,
) -> ComparisonColumns:
    """``create_comparison`` on an asyncio connection in autocommit: committed on return.

    The same checks and the same row, one prepared statement (two if the
    options name markers) sent from the event loop: what ``POST
    /v1/comparisons`` runs, where a thread hand-off and the ORM's session
    cost more than the statement. The row comes back as its columns (as
    ``read_stored_comparison``'s), not an ORM instance: nothing will load or
    change it.
    """
    validated, parsed, check = _defaults() if not options else _validated(options)
    pair = [reference_id] if reference_id == candidate_id else [reference_id, candidate_id]
    if check:
        found = await _stored_now(connection, tenant_id, pair)
        _check_fit(parsed, found, reference_id, candidate_id)
    values = transitions.queued_row(
        tenant_id=tenant_id,
        reference_id=reference_id,
        candidate_id=candidate_id,
        options=validated,
        callback_url=callback_url,
    )
    params = {**values, "options": Jsonb(validated), "pair": pair, "owned": len(pair)}
    async with connection.cursor() as cursor:
        await cursor.execute(_INSERT_IF_OWNED, params, prepare=True)
        inserted = cursor.rowcount == 1
    if not inserted:
        known = await _stored_now(connection, tenant_id, pair)
        raise RecordingNotFound(next(r for r in pair if r not in known))
    return ComparisonColumns(**_every_column(values))


@functools.cache
def _defaults() -> tuple[dict[str, Any], ComparisonOptionsV2, bool]:
    """``_validated(None)``, once: most requests name no options, and validating the
    defaults cost as much as the rest of the request's Python. Shared: never changed."""
    return _validated(None)


def _validated(options: dict[str, Any] | None) -> tuple[dict[str, Any], ComparisonOptionsV2, bool]:
    """The options validated and parsed, and whether they must be checked against the
    stored recordings (raises InvalidOptions).

    Options that name no marker, cut no window and filter nothing fit any pair
    (``needs_recordings``): then the recordings' existence is checked inside the
    INSERT itself, one statement for the whole request.
    """
    validated = validate_options(options)
    parsed = parse_options(validated)
    return validated, parsed, needs_recordings(parsed)


def _check_fit(
    parsed: ComparisonOptionsV2,
    found: dict[uuid.UUID, StoredRecording],
    reference_id: uuid.UUID,
    candidate_id: uuid.UUID,
) -> None:
    for recording_id in (reference_id, candidate_id):
        if recording_id not in found:
            raise RecordingNotFound(recording_id)
    problems = option_problems(parsed, found[reference_id], found[candidate_id])
    if problems:
        raise InvalidOptions(problems)


def _as_inserted(values: dict[str, Any]) -> ComparisonRow:
    # Every column set (the rest None, as inserted): reading one never loads it.
    return ComparisonRow(**_every_column(values))


def _every_column(values: dict[str, Any]) -> dict[str, Any]:
    """An inserted row's columns: ``values``, and None for every column they leave unset."""
    return {key: values.get(key) for key in _COLUMN_KEYS}


async def _stored_now(
    connection: AsyncConnection[Any], tenant_id: uuid.UUID, recording_ids: list[uuid.UUID]
) -> dict[uuid.UUID, StoredRecording]:
    """``stored_recordings`` on an asyncio connection."""
    async with connection.cursor() as cursor:
        await cursor.execute(_STORED, (tenant_id, recording_ids))
        return {
            recording_id: StoredRecording(list(markers), int(frames), float(rate_hz))
            for recording_id, markers, frames, rate_hz in await cursor.fetchall()
        }


def get_comparison(
    *, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> ComparisonRow | None:
    row = session.get(ComparisonRow, comparison_id)
    return row if row is not None and row.tenant_id == tenant_id else None


# Every column a poll shows, and the current result as PostgreSQL's own
# rendering of the stored JSONB (``::text``): the result is never decoded and
# re-encoded in Python, whatever its size or schema_version.
_READ_STORED: Final = f"""
SELECT {", ".join(f"c.{column.name}" for column in _COMPARISONS.c)}, r.result::text AS result_json
FROM comparisons AS c
LEFT JOIN comparison_results AS r
    ON r.comparison_id = c.id AND r.algorithm_version = c.algorithm_version
    AND c.status = '{ComparisonStatus.SUCCEEDED}'
WHERE c.id = %(comparison_id)s AND c.tenant_id = %(tenant_id)s
"""


async def read_stored_comparison(
    *, connection: AsyncConnection[Any], tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> StoredComparison | None:
    """The comparison and its current result's stored JSON text, in one query; None if unknown.

    ``connection`` is an asyncio psycopg connection in autocommit
    (``services.db.async_pool``): the read is one prepared statement.
    """
    async with connection.cursor() as cursor:
        await cursor.execute(
            _READ_STORED, {"comparison_id": comparison_id, "tenant_id": tenant_id}, prepare=True
        )
        found = await cursor.fetchone()
    return None if found is None else StoredComparison(ComparisonColumns(*found[:-1]), found[-1])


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
