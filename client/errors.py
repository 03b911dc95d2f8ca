"""What the client raises: problem+json answers as ``ApiError``, network failures too."""

from __future__ import annotations

import email.utils
import json
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from typing import Any, Final

import httpx

PROBLEM_MEDIA_TYPE: Final = "application/problem+json"
# Worth asking again: the server is busy or a proxy in front of it is.
TRANSIENT_STATUSES: Final = frozenset({429, 502, 503, 504})
# 409 with this code: the first request with our Idempotency-Key is still
# running (a retry of a request whose answer we lost); it will finish.
KEY_IN_USE: Final = "idempotency_key_in_use"


class ClientError(Exception):
    """Anything the client raises on purpose."""


class TransportError(ClientError):
    """The service could not be reached (or stopped answering), after every retry."""


@dataclass
class ApiError(ClientError):
    """An error answer of the API, with the fields of its RFC 9457 problem.

    ``code`` is the stable machine-readable name (``not_c3d``, ``rate_limited``,
    ...); ``errors`` lists ``{field, in, message}`` for a validation problem.
    An answer that is not problem+json (a proxy's 502 page) still becomes an
    ``ApiError``: ``code`` is then ``http_<status>`` and ``detail`` its text.
    """

    status: int
    code: str
    title: str
    detail: str
    type: str | None = None
    instance: str | None = None
    request_id: str | None = None
    errors: list[dict[str, Any]] = field(default_factory=list)
    body: dict[str, Any] = field(default_factory=dict)
    retry_after_s: float | None = None

    def __post_init__(self) -> None:
        super().__init__(str(self))

    def __str__(self) -> str:
        return f"{self.status} {self.code}: {self.detail or self.title}"

    @property
    def transient(self) -> bool:
        """Whether the same request may succeed later (busy, rate limited, key in use)."""
        return self.status in TRANSIENT_STATUSES or (self.status == 409 and self.code == KEY_IN_USE)

    @classmethod
    def from_response(cls, response: httpx.Response) -> ApiError:
        body = _json_object(response)
        retry_after = retry_after_s(response.headers.get("retry-after"))
        if body is None:
            text = " ".join(response.text.split())[:500]
            return cls(
                status=response.status_code,
                code=f"http_{response.status_code}",
                title=response.reason_phrase,
                detail=text or response.reason_phrase,
                retry_after_s=retry_after,
            )
        errors = body.get("errors")
        return cls(
            status=int(body.get("status") or response.status_code),
            code=str(body.get("code") or f"http_{response.status_code}"),
            title=str(body.get("title") or response.reason_phrase),
            detail=str(body.get("detail") or ""),
            type=_optional_str(body.get("type")),
            instance=_optional_str(body.get("instance")),
            request_id=_optional_str(body.get("request_id")),
            errors=[e for e in errors if isinstance(e, dict)] if isinstance(errors, list) else [],
            body=body,
            retry_after_s=retry_after,
        )


class ComparisonNotFinished(ClientError):
    """The comparison has no result yet (it is ``queued`` or ``running``)."""

    def __init__(self, comparison_id: str, status: str) -> None:
        super().__init__(f"comparison {comparison_id} is {status}, not finished")
        self.comparison_id = comparison_id
        self.status = status


class ComparisonFailed(ClientError):
    """The comparison ended ``failed``; ``code`` and ``message`` are the service's."""

    def __init__(self, comparison_id: str, code: str, message: str) -> None:
        super().__init__(f"comparison {comparison_id} failed: {code}: {message}")
        self.comparison_id = comparison_id
        self.code = code
        self.message = message


class WaitTimeout(ClientError):
    """The comparison did not finish within the time given; ``status`` is the last seen."""

    def __init__(self, comparison_id: str, status: str, timeout_s: float) -> None:
        super().__init__(f"comparison {comparison_id} still {status} after {timeout_s:g} s")
        self.comparison_id = comparison_id
        self.status = status


def retry_after_s(value: str | None, *, now: datetime | None = None) -> float | None:
    """``Retry-After`` in seconds from now: delta-seconds or an HTTP date (RFC 9110)."""
    if value is None or not value.strip():
        return None
    value = value.strip()
    try:
        seconds = float(value)
    except ValueError:
        try:
            when = email.utils.parsedate_to_datetime(value)
        except (TypeError, ValueError):
            return None
        if when.tzinfo is None:
            when = when.replace(tzinfo=UTC)
        seconds = (when - (now or datetime.now(UTC))).total_seconds()
    if not math.isfinite(seconds):
        return None
    return max(seconds, 0.0)


def _json_object(response: httpx.Response) -> dict[str, Any] | None:
    media_type = response.headers.get("content-type", "").split(";")[0].strip().lower()
    if media_type not in {PROBLEM_MEDIA_TYPE, "application/json"}:
        return None
    try:
        body = json.loads(response.content)
    except ValueError:
        return None
    return body if isinstance(body, dict) else None


def _optional_str(value: object) -> str | None:
    return None if value is None else str(value)
