"""Structured logs: one JSON object per line on stderr.

Every record carries ``ts``, ``level``, ``logger`` and ``msg``, the fields
passed with ``extra=``, the formatted traceback as ``exc`` when there is one,
and ``request_id`` / ``comparison_id`` when the code that logged runs inside
:func:`log_context`. Context variables follow a request through ``await`` and
into ``run_in_threadpool`` (which copies the context), so a repository's log
line carries the id of the request that caused it without being handed it.

:class:`ContextFilter` copies the ids onto each record as attributes, in the
thread that logged (a handler formatting later, elsewhere, would see another
context); the JSON formatter writes them like any ``extra=`` field, and other
handlers (pytest's ``caplog``, an error tracker) find them on the record too.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from datetime import UTC, datetime
from typing import Any, Final

request_id_var: ContextVar[str | None] = ContextVar("request_id", default=None)
comparison_id_var: ContextVar[str | None] = ContextVar("comparison_id", default=None)

# What every LogRecord has; anything else on a record came from ``extra=``,
# except uvicorn's ``color_message`` (the message again, with ANSI colours).
_RECORD_ATTRIBUTES: Final = frozenset(
    {*logging.LogRecord("", 0, "", 0, "", None, None).__dict__, "message", "asctime", "taskName"}
)
_DROPPED: Final = frozenset({"color_message"})
# ``json.dumps(entry, default=str, ensure_ascii=False)``, the same text, without
# building an encoder for every line (a line per request).
_encode: Final = json.JSONEncoder(default=str, ensure_ascii=False).encode

# Loggers of libraries that install their own handlers; their records go
# through the root's JSON handler instead.
_ADOPTED: Final = ("uvicorn", "uvicorn.error", "uvicorn.access", "celery", "kombu")


class ContextFilter(logging.Filter):
    """Puts the context's ``request_id`` and ``comparison_id`` on every record it passes.

    An id given explicitly with ``extra=`` is left as it is. Never drops a record.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        for name, var in (("request_id", request_id_var), ("comparison_id", comparison_id_var)):
            value = var.get()
            if value is not None and not hasattr(record, name):
                setattr(record, name, value)
        return True


class JsonFormatter(logging.Formatter):
    """Formats a record as one line of JSON (values it cannot encode become strings)."""

    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, Any] = {
            "ts": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in record.__dict__.items():
            if key not in _RECORD_ATTRIBUTES and key not in _DROPPED and not key.startswith("_"):
                entry[key] = value
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        if record.stack_info:
            entry["stack"] = self.formatStack(record.stack_info)
        return _encode(entry)


def configure_logging(level: int | str = logging.INFO) -> None:
    """Send every log record of the process to stderr as JSON lines.

    Idempotent: replaces the root's handlers rather than adding to them.
    uvicorn's access log is quietened because the API's middleware writes one
    line per request itself, with the request id and the duration.
    """
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    handler.addFilter(ContextFilter())
    root = logging.getLogger()
    for old in root.handlers[:]:
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level)
    for name in _ADOPTED:
        adopted = logging.getLogger(name)
        adopted.handlers.clear()
        adopted.propagate = True
    logging.getLogger("uvicorn.access").setLevel(logging.WARNING)


@contextmanager
def log_context(
    *, request_id: str | None = None, comparison_id: str | None = None
) -> Iterator[None]:
    """Within the block, every log line carries the ids given (None leaves one as it is)."""
    tokens = []
    if request_id is not None:
        tokens.append((request_id_var, request_id_var.set(request_id)))
    if comparison_id is not None:
        tokens.append((comparison_id_var, comparison_id_var.set(comparison_id)))
    try:
        yield
    finally:
        for var, token in reversed(tokens):
            var.reset(token)


def current_request_id() -> str | None:
    return request_id_var.get()


__all__ = [
    "ContextFilter",
    "JsonFormatter",
    "comparison_id_var",
    "configure_logging",
    "current_request_id",
    "log_context",
    "request_id_var",
]
