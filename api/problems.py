"""Every error the API answers, as RFC 9457 ``application/problem+json``, in one place.

A problem has ``type`` (a tag URI naming the kind of problem; not meant to be
fetched), ``title``, ``status``, ``detail`` (for the person reading it),
``instance`` (the request path) and two extensions: ``code``, stable for
machines (for a C3D file, the reader's error code), and ``request_id``, the id
the logs carry. Validation problems add ``errors``: one ``{field, in, message}``
per offending input.

Nothing raised inside the API reaches a client as a traceback: an unexpected
exception is logged with its traceback and answered with a bare 500.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from http import HTTPStatus
from typing import Any, Final, Literal

import psycopg
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from api.forms import FieldTooLarge, MalformedForm, NotMultipart
from api.limits import BodyTooLarge
from services.c3d import C3DError
from services.errors import (
    ComparisonNotFound,
    DomainError,
    InvalidCursor,
    InvalidOptions,
    InvalidSort,
    RecordingNotFound,
)
from services.logs import current_request_id
from services.storage import BlobStoreUnavailable, UploadTooLarge
from services.webhooks import UnsafeURL, WebhookNotFound

log = logging.getLogger("c3dsim.api")

MEDIA_TYPE: Final = "application/problem+json"
_TYPE_PREFIX: Final = "tag:c3dsim,2026:problems/"


@dataclass
class Problem(Exception):
    """An error answered as it is; raise it from an endpoint for a one-off case."""

    status: int
    code: str
    detail: str
    title: str | None = None
    errors: list[dict[str, Any]] | None = None
    headers: dict[str, str] = field(default_factory=dict)
    extensions: dict[str, Any] = field(default_factory=dict)

    def response(self, request: Request) -> JSONResponse:
        body: dict[str, Any] = {
            "type": _TYPE_PREFIX + self.code,
            "title": self.title or HTTPStatus(self.status).phrase,
            "status": self.status,
            "detail": self.detail,
            "instance": request.url.path,
            "code": self.code,
        }
        if self.errors is not None:
            body["errors"] = self.errors
        body.update(self.extensions)
        request_id = current_request_id()
        if request_id is not None:
            body["request_id"] = request_id
        return JSONResponse(
            body, status_code=self.status, media_type=MEDIA_TYPE, headers=self.headers
        )


# Starlette's and FastAPI's own refusals: a route no path matches, a method
# the route lacks, a body FastAPI could not decode (not UTF-8, say).
_HTTP_CODES: Final = {400: "malformed_body", 404: "not_found", 405: "method_not_allowed"}

# Every code the API answers, by status, with what it means: the API
# description lists them (api.openapi), and the README's error table says the same.
CODES: Final[dict[int, dict[str, str]]] = {
    400: {"malformed_body": "the body is not well-formed (JSON, multipart or UTF-8)"},
    401: {
        "missing_api_key": "no `Authorization: Bearer <key>` header",
        "bearer_scheme_missing": "an Authorization header without the `Bearer ` scheme",
        "invalid_api_key": "the key is unknown or revoked",
        "missing_metrics_token": "`/metrics` needs its token (C3DSIM_METRICS_TOKEN is set)",
        "invalid_metrics_token": "the metrics token is wrong",
    },
    404: {
        "not_found": "no such path",
        "recording_not_found": "no recording with this id for the key's tenant",
        "comparison_not_found": "no comparison with this id for the key's tenant",
        "result_not_found": "the comparison has no result of this algorithm version",
        "batch_not_found": "no batch with this id for the key's tenant",
        "webhook_not_found": "no webhook with this id for the key's tenant",
    },
    405: {"method_not_allowed": "the path does not take this method (see `Allow`)"},
    409: {
        "idempotency_key_in_use": "a request with this Idempotency-Key is still being answered",
        "comparison_not_succeeded": "the comparison has no result yet (its status is named)",
    },
    413: {
        "body_too_large": "the request body is larger than this route accepts",
        "upload_too_large": "a file is larger than C3DSIM_UPLOAD_LIMIT_BYTES",
        "batch_too_large": "more items than C3DSIM_BATCH_MAX_ITEMS",
    },
    415: {"unsupported_media_type": "send application/json or multipart/form-data"},
    422: {
        "validation_error": "an input is invalid; `errors` names each one",
        "invalid_options": "comparison options are invalid; `errors` names each field",
        "invalid_cursor": "`cursor` is not one this listing handed out",
        "invalid_sort": "`sort` names no sortable field",
        "invalid_batch": "a batch item is invalid; `errors` names it",
        "idempotency_key_reused": "the Idempotency-Key was used for another request",
        "unsafe_url": "the URL points at a private or loopback address",
        "unknown_event_type": "an event type that does not exist",
        "unknown_marker": "a marker the comparison does not have",
        "not_c3d": "the file is not C3D",
        "truncated": "the file ends before its data does",
        "unsupported": "a C3D variant the readers do not support",
        "unreadable": "the file could not be read as C3D",
        "unknown_units": "the file's POINT:UNITS are not a length unit",
        "reader_crashed": "the reader crashed on this file",
        "reader_timeout": "reading the file took longer than the parse limit",
        "reader_out_of_memory": "reading the file needed more memory than allowed",
    },
    429: {
        "rate_limited": "more requests in a minute than C3DSIM_RATE_LIMIT allows for the key",
        "too_many_invalid_keys": "too many unknown keys from this address in a minute",
    },
    503: {
        "database_unavailable": "PostgreSQL cannot be reached; try again",
        "blob_store_unavailable": "the object store cannot be reached; try again",
        "not_ready": "a dependency is down (`/readyz`)",
    },
}


class ProblemError(BaseModel):
    field: str = Field(description="dotted path of the input, e.g. `options.cycles.event_label`")
    in_: Literal["body", "query", "path", "header"] = Field(alias="in")
    message: str


class ProblemDocument(BaseModel):
    """RFC 9457 problem details, as every error of this API is answered."""

    model_config = ConfigDict(extra="allow", title="Problem")

    type: str = Field(description="`tag:c3dsim,2026:problems/<code>`: names the kind")
    title: str
    status: int = Field(ge=400, le=599)
    detail: str = Field(description="for the person reading it")
    instance: str = Field(description="the request path")
    code: str = Field(description="stable, for machines: see the response's codes")
    request_id: str | None = Field(default=None, description="the id the logs carry")
    errors: list[ProblemError] | None = Field(
        default=None, description="one entry per offending input (422)"
    )


def field_error(
    name: str, message: str, *, location: str = "body", code: str = "validation_error"
) -> Problem:
    """A 422 naming one input, shaped like the validation errors FastAPI finds."""
    return Problem(
        status=422,
        code=code,
        title="Invalid request",
        detail=f"{name}: {message}",
        errors=[{"field": name, "in": location, "message": message}],
    )


def _validation_errors(errors: Sequence[Any]) -> list[dict[str, Any]]:
    out = []
    for error in errors:
        loc = [str(part) for part in error.get("loc", ())]
        location = loc[0] if loc and loc[0] in {"body", "query", "path", "header"} else "body"
        name = ".".join(loc[1:] if loc and loc[0] == location else loc) or location
        out.append({"field": name, "in": location, "message": str(error.get("msg", "invalid"))})
    return out


def problem_of(exc: Exception) -> Problem:
    """The problem answering ``exc``; the 500 for anything not known here."""
    if isinstance(exc, Problem):
        return exc
    if isinstance(exc, C3DError):
        return Problem(422, exc.code, exc.message, title="The file could not be read as C3D")
    if isinstance(exc, UploadTooLarge):
        return Problem(413, exc.code, exc.message, extensions={"limit_bytes": exc.limit_bytes})
    if isinstance(exc, RecordingNotFound | ComparisonNotFound | WebhookNotFound):
        return Problem(404, exc.code, exc.message)
    if isinstance(exc, InvalidOptions):
        errors = [
            {"field": f"options.{e.field}" if e.field else "options", "in": "body",
             "message": e.message}
            for e in exc.errors
        ]  # fmt: skip
        return Problem(422, exc.code, exc.message, title="Invalid request", errors=errors)
    if isinstance(exc, UnsafeURL):
        return field_error("url", exc.message, code=exc.code)
    if isinstance(exc, InvalidCursor):
        return field_error("cursor", exc.message, location="query", code=exc.code)
    if isinstance(exc, InvalidSort):
        return field_error("sort", exc.message, location="query", code=exc.code)
    if isinstance(exc, DomainError):
        return Problem(422, exc.code, exc.message)
    if isinstance(exc, RequestValidationError):
        errors = _validation_errors(exc.errors())
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return Problem(422, "validation_error", detail, title="Invalid request", errors=errors)
    if isinstance(exc, FieldTooLarge):
        return field_error(exc.name, str(exc))
    if isinstance(exc, NotMultipart):
        return Problem(415, "unsupported_media_type", str(exc))
    if isinstance(exc, MalformedForm):
        return Problem(400, "malformed_body", str(exc))
    if isinstance(exc, BodyTooLarge):
        return Problem(
            413, "body_too_large", exc.detail, extensions={"limit_bytes": exc.limit_bytes}
        )
    if isinstance(exc, StarletteHTTPException):
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        detail = exc.detail if isinstance(exc.detail, str) else HTTPStatus(exc.status_code).phrase
        if exc.status_code == 404 and detail == "Not Found":
            detail = "no such resource"
        return Problem(exc.status_code, code, detail, headers=dict(exc.headers or {}))
    if isinstance(exc, BlobStoreUnavailable):
        return Problem(
            503, "blob_store_unavailable", "the object store cannot be reached; try again"
        )
    # psycopg's own errors come from the asyncio reads (services.db.async_pool).
    unreachable = OperationalError | InterfaceError | PoolTimeout
    if isinstance(exc, unreachable | psycopg.OperationalError | psycopg.InterfaceError) or (
        isinstance(exc, DBAPIError) and exc.connection_invalidated
    ):
        return Problem(503, "database_unavailable", "the database cannot be reached; try again")
    return Problem(500, "internal_error", "an unexpected error occurred; it has been logged")


def _allowed_methods(request: Request) -> str:
    """Every method the description gives this path (Starlette names only one route's).

    The router leaves the route it matched by path in the scope, a 405 too.
    """
    template = getattr(request.scope.get("route"), "path", None)
    described = request.app.openapi().get("paths", {}).get(template, {})
    methods = {method.upper() for method in described}
    if "GET" in methods:
        methods.add("HEAD")
    return ", ".join(sorted(methods))


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    problem = problem_of(exc)
    if problem.status == 405:
        allowed = _allowed_methods(request)
        if allowed:
            problem.headers = {**problem.headers, "Allow": allowed}
    if problem.status == 503:
        # A server down is the operator's news, not a bug: no traceback.
        log.warning(
            "request failed: %s: %s",
            type(exc).__name__,
            " ".join(str(exc).split())[:300],
            extra={"path": request.url.path, "status": problem.status},
        )
    elif problem.status >= 500:
        # The traceback goes to the log, never into the body.
        log.error(
            "request failed: %s",
            type(exc).__name__,
            exc_info=exc,
            extra={"path": request.url.path, "status": problem.status},
        )
    return problem.response(request)


def answer_unhandled(request: Request, exc: Exception) -> JSONResponse:
    """The 500 for an exception no handler took (used by the request middleware)."""
    log.error(
        "unhandled exception: %s",
        type(exc).__name__,
        exc_info=exc,
        extra={"path": request.url.path, "status": 500},
    )
    return problem_of(exc).response(request)


_HANDLED: Final[tuple[type[Exception], ...]] = (
    Problem,
    C3DError,
    UploadTooLarge,
    DomainError,
    RequestValidationError,
    MalformedForm,
    StarletteHTTPException,
    OperationalError,
    InterfaceError,
    PoolTimeout,
    DBAPIError,
    psycopg.OperationalError,
    psycopg.InterfaceError,
    BlobStoreUnavailable,
)


def install(app: FastAPI) -> None:
    """Register the handlers (anything else is answered by the request middleware)."""
    for exc_type in _HANDLED:
        app.add_exception_handler(exc_type, _handle)


__all__ = [
    "CODES",
    "MEDIA_TYPE",
    "Problem",
    "ProblemDocument",
    "answer_unhandled",
    "field_error",
    "install",
    "problem_of",
]
