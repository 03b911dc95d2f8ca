"""``/v1/comparisons``: ask for a comparison (queued for a worker), poll it, list them."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import re
import time
import uuid
from datetime import datetime
from typing import Annotated, Any, Final

from fastapi import APIRouter, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import AnyHttpUrl, BaseModel, ConfigDict, Field, ValidationError
from starlette.requests import ClientDisconnect

from api.auth import require_tenant
from api.completions import RECHECK_S
from api.deps import AppServices, ServicesDep, SessionDep, StoredText, TenantDep, services_of
from api.direct_routes import direct_route
from api.forms import MalformedForm
from api.idempotency import HEADER as IDEMPOTENCY_HEADER
from api.idempotency import IdempotencyDep, get_idempotency
from api.limits import OPTIONS_JSON_LIMIT_BYTES
from api.openapi import OptionsJSON, ResultJSON, component
from api.params import Cursor
from api.problems import MEDIA_TYPE, Problem, field_error
from api.recordings import store_received
from api.stored_json import FastJSONResponse, with_stored
from api.uploads import ReceivedForm, receive_form
from broker.drain import publish_comparison_now
from services.comparison_lifecycle import FINAL, ComparisonStatus
from services.comparison_lifecycle.transitions import POOLED_COLUMNS
from services.comparisons import (
    SORTS,
    ComparisonColumns,
    StoredComparison,
    create_comparison_now,
    list_comparisons,
    read_stored_comparison,
)
from services.db.models import ComparisonRow
from services.errors import ComparisonNotFound
from services.options import validate_options
from services.recordings import RecordingMeta
from services.webhooks import AllowList, UnsafeURL, check_url

log = logging.getLogger("c3dsim.api.comparisons")

router = APIRouter(prefix="/v1/comparisons", tags=["comparisons"])

FILE_FIELDS: Final = ("reference", "candidate")
TEXT_FIELDS: Final = frozenset({"options", "callback_url"})
# The gate (api.gate) refuses more already; this guards an app built without it.
_JSON_LIMIT_BYTES: Final = OPTIONS_JSON_LIMIT_BYTES
_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}

MAX_WAIT_S: Final = 30.0


class ComparisonCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reference_id: uuid.UUID
    candidate_id: uuid.UUID
    options: OptionsJSON | None = Field(
        default=None, description="the analysis to run (schema 2; `{}` or none: the paper's)"
    )
    callback_url: AnyHttpUrl | None = Field(default=None, max_length=2048)


class Indicators(BaseModel):
    pearson: float | None
    mse: float | None
    rmse: float | None
    coverage: float | None
    frames_compared: int | None
    markers_compared: int | None


class ComparisonFailure(BaseModel):
    code: str
    message: str


class ComparisonSummary(BaseModel):
    id: uuid.UUID
    status: ComparisonStatus
    reference_id: uuid.UUID | None = Field(description="null once the recording is deleted")
    candidate_id: uuid.UUID | None = Field(description="null once the recording is deleted")
    reference_deleted: bool
    candidate_deleted: bool
    options: OptionsJSON = Field(description="as given, every default filled in")
    callback_url: str | None
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    algorithm_version: str | None
    indicators: Indicators | None
    error: ComparisonFailure | None

    @classmethod
    def fields_of(cls, row: ComparisonRow | ComparisonColumns) -> dict[str, Any]:
        """The summary as plain JSON-ready values (what ``of`` validates, what a poll sends).

        ``row`` is a ``ComparisonRow`` or its ``ComparisonColumns`` read without the ORM
        (``create_comparison_now``'s, ``read_stored_comparison``'s).
        """
        succeeded = row.status == ComparisonStatus.SUCCEEDED
        failed = row.status == ComparisonStatus.FAILED
        return {
            "id": row.id,
            "status": row.status,
            "reference_id": row.reference_id,
            "candidate_id": row.candidate_id,
            # The comparison keeps its numbers after a recording is deleted.
            "reference_deleted": row.reference_id is None,
            "candidate_deleted": row.candidate_id is None,
            "options": row.options,
            "callback_url": row.callback_url,
            "created_at": row.created_at,
            "started_at": row.started_at,
            "finished_at": row.finished_at,
            "algorithm_version": row.algorithm_version,
            "indicators": {name: getattr(row, name) for name in POOLED_COLUMNS}
            if succeeded
            else None,
            "error": {
                "code": row.error_code or "internal_error",
                "message": row.error_message or "",
            }
            if failed
            else None,
        }

    @classmethod
    def of(cls, row: ComparisonRow) -> ComparisonSummary:
        return cls(**cls.fields_of(row))


class ComparisonOut(ComparisonSummary):
    result: ResultJSON | None = Field(
        description="the comparison's result (as `c3dsim compare --json`) once succeeded, "
        "as it was stored: a result computed by an earlier version keeps its own "
        "`schema_version`"
    )


class ComparisonPage(BaseModel):
    items: list[ComparisonSummary]
    next_cursor: str | None


_CREATE_BODY: Final = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {"schema": component(ComparisonCreate)},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": list(FILE_FIELDS),
                    "additionalProperties": False,
                    "properties": {
                        "reference": {"type": "string", "format": "binary"},
                        "candidate": {"type": "string", "format": "binary"},
                        "options": {
                            "type": "string",
                            "contentMediaType": "application/json",
                            "description": "the options as a JSON object (as in the JSON body)",
                        },
                        "callback_url": {"type": "string", "format": "uri", "maxLength": 2048},
                    },
                }
            },
        },
    }
}


async def _create_and_publish(
    services: AppServices,
    tenant_id: uuid.UUID,
    reference_id: uuid.UUID,
    candidate_id: uuid.UUID,
    options: dict[str, Any] | None,
    callback_url: str | None,
) -> ComparisonColumns:
    if callback_url is not None:
        # The SSRF guard, as for /v1/webhooks (and again before every send);
        # in a thread: it resolves the host name.
        try:
            await run_in_threadpool(
                check_url,
                callback_url,
                allow=AllowList.parse(services.settings.webhook_allow_hosts),
            )
        except UnsafeURL as exc:
            raise field_error("callback_url", exc.message, code=exc.code) from None
    # From the event loop, in autocommit: committed when it returns.
    async with services.reads.connection() as connection:
        row = await create_comparison_now(
            connection=connection,
            tenant_id=tenant_id,
            reference_id=reference_id,
            candidate_id=candidate_id,
            options=options,
            callback_url=callback_url,
        )
    # Before anything can announce it: a wait for it then needs no read first.
    services.completions.created(str(row.id), tenant_id)
    # Only now: a worker must find the row the message names. If Redis is
    # down the comparison still exists, queued; the row is what counts (the
    # sweeper publishes it again).
    try:
        await publish_comparison_now(
            services.redis,
            row.id,
            slots=services.settings.drain_slots,
            slot_ttl_s=services.settings.drain_slot_ttl_s,
        )
    except Exception:
        log.exception("could not queue a comparison", extra={"comparison_id": str(row.id)})
    return row


async def _json_request(request: Request) -> ComparisonCreate:
    body = bytearray()
    try:
        async for chunk in request.stream():
            body += chunk
            if len(body) > _JSON_LIMIT_BYTES:
                raise Problem(413, "body_too_large", f"the body exceeds {_JSON_LIMIT_BYTES} bytes")
    except ClientDisconnect:
        raise MalformedForm("the client disconnected before the body ended") from None
    try:
        return ComparisonCreate.model_validate_json(bytes(body))
    except ValidationError as exc:
        raise RequestValidationError(
            [{**error, "loc": ("body", *error["loc"])} for error in exc.errors()]
        ) from None


async def _multipart_request(
    request: Request, services: AppServices, tenant_id: uuid.UUID
) -> tuple[uuid.UUID, uuid.UUID, dict[str, Any] | None, str | None]:
    """Store both files as recordings (each as if uploaded alone); their ids and the rest."""
    form: ReceivedForm = await receive_form(
        request, settings=services.settings, file_fields=FILE_FIELDS, text_fields=TEXT_FIELDS
    )
    try:
        # Everything that can be refused without reading a file is checked first.
        options = form.json_object("options")
        validate_options(options)
        callback_url = form.text("callback_url")
        if callback_url is not None:
            try:
                callback_url = str(AnyHttpUrl(callback_url))
            except ValidationError:
                raise field_error("callback_url", "not an http(s) URL") from None
        ids = []
        for name in FILE_FIELDS:
            row, _ = await run_in_threadpool(
                store_received, services, tenant_id, form.files[name], RecordingMeta()
            )
            ids.append(row.id)
    finally:
        form.discard()
    return ids[0], ids[1], options, callback_url


async def _create_directly(request: Request) -> Response | None:
    """``create`` with its dependencies read as FastAPI solves them (``api.direct_routes``)."""
    services = services_of(request)
    tenant_id = await require_tenant(request)
    idempotency = await get_idempotency(request, request.headers.get(IDEMPOTENCY_HEADER))
    return await create(request, services, tenant_id, idempotency)


@direct_route(
    router,
    "",
    methods=["POST"],
    direct=_create_directly,
    status_code=202,
    response_model=ComparisonSummary,
    summary="Ask for a comparison",
    description="JSON naming two stored recordings, or multipart with the files `reference` "
    "and `candidate` (stored as recordings first, as `POST /v1/recordings` would). The "
    "comparison is queued for a worker; poll `Location` until it has succeeded or failed.",
    responses={404: _PROBLEM, 413: _PROBLEM, 415: _PROBLEM, 422: _PROBLEM},
    openapi_extra=_CREATE_BODY,
)
async def create(
    request: Request, services: ServicesDep, tenant_id: TenantDep, idempotency: IdempotencyDep
) -> JSONResponse:
    content_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if content_type == "multipart/form-data":
        reference_id, candidate_id, options, callback_url = await _multipart_request(
            request, services, tenant_id
        )
    elif content_type in {"application/json", ""} or content_type.endswith("+json"):
        body = await _json_request(request)
        reference_id, candidate_id = body.reference_id, body.candidate_id
        options = body.options
        callback_url = None if body.callback_url is None else str(body.callback_url)
    else:
        raise Problem(
            415,
            "unsupported_media_type",
            "send application/json or multipart/form-data",
        )
    # What the request asks for, once read: a multipart retry's files are stored
    # recordings by now (the same bytes: the same ids), its boundary is new.
    replay = await idempotency.begin(
        {
            "reference_id": reference_id,
            "candidate_id": candidate_id,
            "options": options,
            "callback_url": callback_url,
        }
    )
    if replay is not None:
        return replay
    try:
        row = await _create_and_publish(
            services, tenant_id, reference_id, candidate_id, options, callback_url
        )
    except Exception:
        await idempotency.abandon()
        raise
    return await idempotency.finish(
        FastJSONResponse(
            ComparisonSummary.fields_of(row),
            status_code=202,
            headers={"Location": f"/v1/comparisons/{row.id}"},
        )
    )


async def _read(
    services: AppServices, tenant_id: uuid.UUID, comparison_id: uuid.UUID
) -> StoredComparison:
    async with services.reads.connection() as connection:
        found = await read_stored_comparison(
            connection=connection, tenant_id=tenant_id, comparison_id=comparison_id
        )
    if found is None:
        raise ComparisonNotFound(comparison_id)
    return found


def requested_wait_s(prefer: str | None) -> float:
    """The ``wait`` preference of a ``Prefer`` header (RFC 7240), bounded; 0 if none."""
    for preference in (prefer or "").split(","):
        name, _, value = preference.partition("=")
        if name.strip().lower() == "wait":
            try:
                seconds = float(value.strip().strip('"'))
            except ValueError:
                return 0.0  # an unusable preference is ignored, as the RFC asks
            # nan compares false with everything and would pass min/max as it is.
            return min(max(seconds, 0.0), MAX_WAIT_S) if not math.isnan(seconds) else 0.0
    return 0.0


async def _read_once_final(
    services: AppServices, tenant_id: uuid.UUID, comparison_id: uuid.UUID, wait_s: float
) -> StoredComparison:
    """The comparison once it has succeeded or failed, or as it is after ``wait_s``."""
    deadline = time.monotonic() + wait_s
    key = str(comparison_id)
    # Listening before the first read: a finish announced in between is not missed.
    async with services.completions.watch(key) as finished:
        # One this process just queued cannot have finished unannounced: read it
        # once it is announced (or at the recheck), not before as well.
        comparison = (
            None
            if services.completions.unfinished(key, tenant_id)
            else await _read(services, tenant_id, comparison_id)
        )
        while comparison is None or comparison.row.status not in FINAL:
            remaining = deadline - time.monotonic()
            if remaining > 0:
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(min(remaining, RECHECK_S)):
                        await finished.wait()
                finished.clear()
            elif comparison is not None:
                break
            comparison = await _read(services, tenant_id, comparison_id)
    return comparison


# The path parameter as FastAPI would take it without doubt: a canonical UUID.
_CANONICAL_UUID: Final = re.compile(
    r"[0-9a-fA-F]{8}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{4}-[0-9a-fA-F]{12}"
)


async def _get_directly(request: Request) -> Response | None:
    """``get`` with its parameters read as FastAPI solves them (``api.direct_routes``)."""
    raw_id = request.path_params.get("comparison_id")
    if not isinstance(raw_id, str) or _CANONICAL_UUID.fullmatch(raw_id) is None:
        return None  # FastAPI validates it (a 422 naming the parameter)
    services = services_of(request)
    tenant_id = await require_tenant(request)
    return await get(uuid.UUID(raw_id), services, tenant_id, request.headers.get("prefer"))


@direct_route(
    router,
    "/{comparison_id}",
    methods=["GET"],
    direct=_get_directly,
    response_model=ComparisonOut,
    summary="A comparison: its status, and its result once it has one",
    description="With `Prefer: wait=N` (RFC 7240, N up to 30 seconds) the answer waits "
    "until the comparison has succeeded or failed, or N seconds have passed: one request "
    "instead of a polling loop.",
    responses={404: _PROBLEM},
)
async def get(
    comparison_id: uuid.UUID,
    services: ServicesDep,
    tenant_id: TenantDep,
    prefer: Annotated[str | None, Header(description="e.g. `wait=10`")] = None,
) -> Response:
    wait_s = requested_wait_s(prefer)
    if wait_s <= 0:
        comparison = await _read(services, tenant_id, comparison_id)
    else:
        comparison = await _read_once_final(services, tenant_id, comparison_id, wait_s)
    headers = {"Preference-Applied": f"wait={wait_s:g}"} if wait_s > 0 else None
    # The result goes out as PostgreSQL stored it: spliced, not decoded and re-encoded.
    envelope = ComparisonSummary.fields_of(comparison.row)
    body = with_stored(envelope, "result", comparison.result_json)
    return Response(body, media_type="application/json", headers=headers)


@router.get(
    "",
    response_model=ComparisonPage,
    summary="List comparisons",
    description="Filters combine. `recording_id` and `subject` match either side. `sort` is "
    "`created_at`, `pearson`, `mse`, `rmse` or `coverage`, with `-` for descending "
    "(default `-created_at`); comparisons without a result sort last.",
    responses={422: _PROBLEM},
)
def list_(
    session: SessionDep,
    tenant_id: TenantDep,
    recording_id: uuid.UUID | None = None,
    subject: StoredText | None = None,
    status: ComparisonStatus | None = None,
    sort: Annotated[str, Query(json_schema_extra={"enum": list(SORTS)})] = "-created_at",
    cursor: Cursor = None,
    limit: Annotated[int, Query(ge=1, le=500)] = 50,
) -> ComparisonPage:
    page = list_comparisons(
        session=session,
        tenant_id=tenant_id,
        recording_id=recording_id,
        subject=subject,
        status=status,
        sort=sort,
        cursor=cursor,
        limit=limit,
    )
    return ComparisonPage(
        items=[ComparisonSummary.of(row) for row in page.items], next_cursor=page.next_cursor
    )
