"""Every result a comparison has had: one per algorithm version, the newest current.

A recomputation with a newer algorithm adds a row beside the older ones
(``comparison_results`` is unique on ``(comparison_id, algorithm_version)``);
the comparison's own pooled columns and ``algorithm_version`` are the newest's.
Each result's curves (mean cycles, DTW path) are a blob beside it, keyed by
comparison and algorithm version (``services.results.curves``).
"""

from __future__ import annotations

import uuid
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import ColumnExpressionArgument, Table, Text, func, select
from sqlalchemy.orm import Session

from services.db.models import ComparisonResultRow, ComparisonRow
from services.errors import ComparisonNotFound
from services.results.curves import Curves, curves_key
from services.results.legacy import legacy_curves
from services.storage.blobs import BlobNotFound, BlobStore


def list_results(
    *, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> list[ComparisonResultRow] | None:
    """The comparison's results, newest first; None if it is not the tenant's comparison."""
    owner = session.scalar(select(ComparisonRow.tenant_id).where(ComparisonRow.id == comparison_id))
    if owner != tenant_id:
        return None
    query = (
        select(ComparisonResultRow)
        .where(ComparisonResultRow.comparison_id == comparison_id)
        .order_by(ComparisonResultRow.computed_at.desc(), ComparisonResultRow.id.desc())
    )
    return list(session.scalars(query))


def get_result(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    comparison_id: uuid.UUID,
    algorithm_version: str | ColumnExpressionArgument[str | None],
) -> ComparisonResultRow | None:
    """The result one algorithm version computed, if the comparison is the tenant's and has it.

    ``algorithm_version`` may be ``ComparisonRow.algorithm_version``: the current result.
    """
    query = (
        select(ComparisonResultRow)
        .join(ComparisonRow, ComparisonRow.id == ComparisonResultRow.comparison_id)
        .where(
            ComparisonRow.id == comparison_id,
            ComparisonRow.tenant_id == tenant_id,
            ComparisonResultRow.algorithm_version == algorithm_version,
        )
    )
    return session.scalars(query).one_or_none()


def get_curves(
    *, session: Session, blobs: BlobStore, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> Curves | None:
    """The curves of the comparison's current result; None when it has none.

    Raises ``ComparisonNotFound`` (unknown, or another tenant's). A schema-1
    result kept its mean cycles inside its JSON: they are read from there.
    """
    row = session.scalar(
        select(ComparisonRow).where(
            ComparisonRow.id == comparison_id, ComparisonRow.tenant_id == tenant_id
        )
    )
    if row is None:
        raise ComparisonNotFound(comparison_id)
    current = get_result(
        session=session,
        tenant_id=tenant_id,
        comparison_id=comparison_id,
        algorithm_version=ComparisonRow.algorithm_version,
    )
    if current is None:
        return None
    return read_curves(
        blobs=blobs,
        comparison_id=comparison_id,
        algorithm_version=current.algorithm_version,
        result=current.result,
    )


def read_curves(
    *,
    blobs: BlobStore,
    comparison_id: uuid.UUID,
    algorithm_version: str,
    result: dict[str, Any],
) -> Curves | None:
    """The curves stored beside one result (or inside it, schema 1); None when it has none."""
    if result.get("schema_version") != 2:
        return legacy_curves(result)
    if not result.get("curves"):
        return None
    try:
        return Curves.from_bytes(blobs.read_bytes(curves_key(comparison_id, algorithm_version)))
    except BlobNotFound:
        return None


@dataclass(frozen=True, slots=True)
class StoredResult:
    """One result's columns, its JSON text as stored (unparsed), and whether it is current."""

    row: Any  # the comparison_results columns but ``result``, read by name
    result_json: str
    current: bool


def get_stored_result(
    *, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID, algorithm_version: str
) -> StoredResult | None:
    """``get_result`` with the result as PostgreSQL's text of the stored JSONB, in one query.

    ``current``: no result of the comparison is newer (the order of ``list_results``).
    """
    this = ComparisonResultRow
    other = cast(Table, this.__table__).alias("other").c
    newer = (
        select(func.count())
        .where(
            other.comparison_id == this.comparison_id,
            (other.computed_at > this.computed_at)
            | ((other.computed_at == this.computed_at) & (other.id > this.id)),
        )
        .scalar_subquery()
    )
    columns = [c for c in cast(Table, this.__table__).c if c.name != "result"]
    query = (
        select(*columns, ComparisonResultRow.result.cast(Text), newer == 0)
        .join(ComparisonRow, ComparisonRow.id == ComparisonResultRow.comparison_id)
        .where(
            ComparisonRow.id == comparison_id,
            ComparisonRow.tenant_id == tenant_id,
            ComparisonResultRow.algorithm_version == algorithm_version,
        )
    )
    found = session.execute(query).one_or_none()
    return None if found is None else StoredResult(found, found[-2], bool(found[-1]))
