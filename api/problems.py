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
from typing import Any, Final

import psycopg
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from api.forms import FieldTooLarge, MalformedForm, NotMultipart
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


def _problem_of(exc: Exception) -> Problem:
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
    if isinstance(exc, StarletteHTTPException):
        code = "not_found" if exc.status_code == 404 else f"http_{exc.status_code}"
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


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    problem = _problem_of(exc)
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
    return _problem_of(exc).response(request)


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


__all__ = ["MEDIA_TYPE", "Problem", "answer_unhandled", "field_error", "install"]
