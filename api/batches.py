"""``/v1/batches``: many comparisons, recomputations or re-parses at once; their progress."""

from __future__ import annotations

import logging
import uuid
from datetime import datetime
from typing import Annotated, Any, Final, Literal

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, model_validator
from starlette.background import BackgroundTask

from api.deps import AppServices, ServicesDep, SessionDep, TenantDep
from api.idempotency import IdempotencyDep
from api.openapi import OptionsJSON
from api.params import Cursor
from api.problems import MEDIA_TYPE, Problem
from broker.queue import publish_batch_items
from services.batches import (
    BatchCounts,
    BatchNotFound,
    BatchTooLarge,
    ComparisonSelection,
    CreatedBatch,
    InvalidBatch,
    RecordingSelection,
    batch_counts,
    create_compare_batch,
    create_compare_batch_of_selection,
    create_recompute_batch,
    create_reparse_batch,
    get_batch,
    list_batches,
)
from services.db.models_batches import BatchRow
from services.text import StoredStr

log = logging.getLogger("c3dsim.api.batches")

router = APIRouter(prefix="/v1/batches", tags=["batches"])

_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}
# Bounded so that a client's typo cannot ask for an unbounded list; the
# settings' batch_max_items is the limit that counts (checked again in services).
_HARD_MAX_PAIRS: Final = 100_000


class Pair(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reference_id: uuid.UUID
    candidate_id: uuid.UUID


class SelectionIn(BaseModel):
    """Finished comparisons of the tenant to run again with the current algorithm."""

    model_config = ConfigDict(extra="forbid")

    subject: StoredStr | None = Field(default=None, max_length=200, description="either side's")
    session: StoredStr | None = Field(default=None, max_length=200, description="either side's")
    status: Literal["succeeded", "failed"] | None = None
    algorithm_version_not: StoredStr | None = Field(default=None, max_length=200)
    older_than_current: bool = Field(
        default=False, description="the current result is not the current algorithm's"
    )


class ReparseIn(BaseModel):
    """Recordings to parse again from their original with this build's reader."""

    model_config = ConfigDict(extra="forbid")

    subject: StoredStr | None = Field(default=None, max_length=200)
    session: StoredStr | None = Field(default=None, max_length=200)
    reader_version_not: StoredStr | None = Field(default=None, max_length=200)
    outdated: bool = Field(default=False, description="parsed by another version of its reader")
    recompute: bool = Field(
        default=False,
        description="then compute each one's finished comparisons again, as items of the batch",
    )


def _given(name: str) -> dict[str, Any]:
    return {"required": [name], "properties": {name: {"not": {"type": "null"}}}}


class BatchCreate(BaseModel):
    # The rules of _one_kind, stated for JSON Schema: exactly one kind, and no
    # options with reparse. No `pairs` example: pairs must name the tenant's
    # recordings, and a made-up id is refused (422, naming the pair).
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "oneOf": [_given("pairs"), _given("selection"), _given("reparse")],
            "not": {"allOf": [_given("reparse"), _given("options")]},
            "examples": [
                {"selection": {"older_than_current": True}},
                {"reparse": {"outdated": True, "recompute": True}},
            ],
        },
    )

    pairs: list[Pair] | None = Field(default=None, min_length=1, max_length=_HARD_MAX_PAIRS)
    options: OptionsJSON | None = Field(
        default=None,
        description="with `pairs`: the options of every comparison; with `selection`: new "
        "comparisons of the selected ones' pairs with these options (without: the selected "
        "comparisons run again as they are, with the current algorithm)",
    )
    selection: SelectionIn | None = None
    reparse: ReparseIn | None = None

    @model_validator(mode="after")
    def _one_kind(self) -> BatchCreate:
        given = [
            name for name in ("pairs", "selection", "reparse") if getattr(self, name) is not None
        ]
        if len(given) != 1:
            raise ValueError("give exactly one of pairs, selection, reparse")
        if self.options is not None and self.reparse is not None:
            raise ValueError("options go with pairs or a selection, not with reparse")
        return self


class Counts(BaseModel):
    queued: int
    running: int
    succeeded: int
    failed: int


class BatchOut(BaseModel):
    id: uuid.UUID
    kind: Literal["compare", "recompute", "reparse"]
    status: Literal["running", "completed"]
    total: int
    counts: Counts
    progress: float = Field(description="ended items / total (1.0 for an empty batch)")
    request: dict[str, Any] = Field(description="the options or selection asked for")
    created_at: datetime
    finished_at: datetime | None

    @classmethod
    def of(cls, row: BatchRow, counts: BatchCounts) -> BatchOut:
        # Every count from one query (one snapshot): they add up to total.
        ended = counts.succeeded + counts.failed
        return cls(
            id=row.id,
            kind=row.kind,  # type: ignore[arg-type]
            status="completed" if row.finished_at is not None else "running",
            total=row.total,
            counts=Counts(
                queued=counts.queued,
                running=counts.running,
                succeeded=counts.succeeded,
                failed=counts.failed,
            ),
            progress=ended / row.total if row.total else 1.0,
            request=row.request,
            created_at=row.created_at,
            finished_at=row.finished_at,
        )


class BatchPage(BaseModel):
    items: list[BatchOut]
    next_cursor: str | None


def _create(
    services: AppServices, tenant_id: uuid.UUID, body: BatchCreate
) -> tuple[BatchOut, list[uuid.UUID]]:
    limit = services.settings.batch_max_items
    with services.session_factory() as session:
        try:
            created: CreatedBatch
            if body.pairs is not None:
                created = create_compare_batch(
                    session=session,
                    tenant_id=tenant_id,
                    pairs=[(p.reference_id, p.candidate_id) for p in body.pairs],
                    options=body.options,
                    max_items=limit,
                )
            elif body.selection is not None and body.options is not None:
                created = create_compare_batch_of_selection(
                    session=session,
                    tenant_id=tenant_id,
                    selection=ComparisonSelection(**body.selection.model_dump()),
                    options=body.options,
                    max_items=limit,
                )
            elif body.selection is not None:
                created = create_recompute_batch(
                    session=session,
                    tenant_id=tenant_id,
                    selection=ComparisonSelection(**body.selection.model_dump()),
                    max_items=limit,
                )
            else:
                assert body.reparse is not None
                created = create_reparse_batch(
                    session=session,
                    tenant_id=tenant_id,
                    selection=RecordingSelection(**body.reparse.model_dump()),
                    max_items=limit,
                )
        except InvalidBatch as exc:
            raise Problem(
                422, exc.code, exc.message, title="Invalid request",
                errors=[{"field": e.field, "in": "body", "message": e.message}
                        for e in exc.errors],
            ) from None  # fmt: skip
        except BatchTooLarge as exc:
            raise Problem(
                413, exc.code, exc.message, extensions={"limit": exc.limit, "count": exc.count}
            ) from None
        session.commit()
        counts = BatchCounts(queued=len(created.item_ids))
        return BatchOut.of(created.batch, counts), created.item_ids


def _publish(services: AppServices, batch_id: uuid.UUID, item_ids: list[uuid.UUID]) -> None:
    # After the commit, so that a worker finds every row its message names. If
    # Redis is down (or this process dies half-way) the items stay queued and
    # the batch sweep publishes them once the batch queue has run dry.
    try:
        publish_batch_items(services.celery, item_ids)
    except Exception:
        log.exception("could not queue a batch's items", extra={"batch_id": str(batch_id)})


@router.post(
    "",
    status_code=202,
    response_model=BatchOut,
    summary="Ask for a batch",
    description="One of: `pairs` (with `options`): a new comparison per pair; `selection`: "
    "the tenant's finished comparisons matching every filter, computed again with the "
    "current algorithm (their older results stay, under `/results`); `reparse`: recordings "
    "parsed again from their original with this build's reader. Items run on the `batch` "
    "queue, after interactive work. Poll `Location`; `batch.completed` is sent once at the end.",
    responses={404: _PROBLEM, 413: _PROBLEM, 422: _PROBLEM},
)
async def create(
    body: BatchCreate, services: ServicesDep, tenant_id: TenantDep, idempotency: IdempotencyDep
) -> JSONResponse:
    replay = await idempotency.begin(body.model_dump(mode="json"))
    if replay is not None:
        return replay
    try:
        out, item_ids = await run_in_threadpool(_create, services, tenant_id, body)
    except Exception:
        await idempotency.abandon()
        raise
    # Thousands of messages take a second or so to publish: after the answer
    # (Starlette runs a response's background task once it is sent).
    return await idempotency.finish(
        JSONResponse(
            out.model_dump(mode="json"),
            status_code=202,
            headers={"Location": f"/v1/batches/{out.id}"},
            background=BackgroundTask(run_in_threadpool, _publish, services, out.id, item_ids),
        )
    )


@router.get(
    "/{batch_id}",
    response_model=BatchOut,
    summary="A batch: its items per status and its progress",
    responses={404: _PROBLEM},
)
def get(batch_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep) -> BatchOut:
    row = get_batch(session=session, tenant_id=tenant_id, batch_id=batch_id)
    if row is None:
        not_found = BatchNotFound(batch_id)
        raise Problem(404, not_found.code, not_found.message)
    return BatchOut.of(row, batch_counts(session=session, batch_ids=[row.id])[row.id])


@router.get("", response_model=BatchPage, summary="List batches, newest first")
def list_(
    session: SessionDep,
    tenant_id: TenantDep,
    cursor: Cursor = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> BatchPage:
    page = list_batches(session=session, tenant_id=tenant_id, cursor=cursor, limit=limit)
    counts = batch_counts(session=session, batch_ids=[row.id for row in page.items])
    return BatchPage(
        items=[BatchOut.of(row, counts[row.id]) for row in page.items],
        next_cursor=page.next_cursor,
    )
