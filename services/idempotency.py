"""Idempotency keys: a retry with the same key, from the same tenant, gets the first answer.

``claim`` inserts the key (``processing``) in its own committed transaction
before any work, so that of two requests racing with one key exactly one
goes ahead: the other finds the row. ``complete`` stores the answer once the
work is committed; ``release`` deletes the row when the work failed, so that
the client may try again with the same key. An expired row is replaced.

A request is identified by a fingerprint (``fingerprint(method, path, parts)``):
the same key sent with a different request is the client's bug and is refused.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Final, cast

from sqlalchemy import Table, delete, or_, select, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.orm import Session

from services.db.models import utcnow
from services.db.models_idempotency import IdempotencyKeyRow
from services.errors import DomainError

# A row left `processing` this long belongs to a request whose process died:
# the key is free again (longer than any upload, parse and commit takes).
STALE_PROCESSING_S: Final = 600.0

_KEYS = cast(Table, IdempotencyKeyRow.__table__)


class IdempotencyKeyInUse(DomainError):
    code = "idempotency_key_in_use"

    def __init__(self) -> None:
        super().__init__(
            "a request with this Idempotency-Key is still being processed; retry when it is done"
        )


class IdempotencyKeyReused(DomainError):
    code = "idempotency_key_reused"

    def __init__(self) -> None:
        super().__init__(
            "this Idempotency-Key was used for a different request; use a new key for a new request"
        )


@dataclass(frozen=True, slots=True)
class StoredResponse:
    status_code: int
    body: dict[str, Any]
    headers: dict[str, str]


def fingerprint(method: str, path: str, parts: dict[str, Any]) -> str:
    """``METHOD path sha256:<hex>`` of the request's meaningful parts, as canonical JSON."""
    canonical = json.dumps(parts, sort_keys=True, separators=(",", ":"), default=str)
    digest = hashlib.sha256(canonical.encode()).hexdigest()
    return f"{method.upper()} {path} sha256:{digest}"


def claim(
    *,
    session_factory: Callable[[], Session],
    tenant_id: uuid.UUID,
    key: str,
    request_fingerprint: str,
    ttl_s: float,
    now: datetime | None = None,
) -> StoredResponse | None:
    """None: the key is this request's now, go ahead. Else the first request's answer.

    Raises ``IdempotencyKeyInUse`` while the first request is still processing,
    ``IdempotencyKeyReused`` when the key came with a different request.
    Commits.
    """
    now = now or utcnow()
    c = _KEYS.c
    this_key = (c.tenant_id == tenant_id, c.key == key)
    for _ in range(3):  # the row may vanish between the conflict and the read
        with session_factory() as session, session.begin():
            session.execute(
                delete(_KEYS).where(
                    *this_key,
                    or_(
                        c.expires_at <= now,
                        (c.state == "processing")
                        & (c.created_at < now - timedelta(seconds=STALE_PROCESSING_S)),
                    ),
                )
            )
            inserted = session.scalar(
                pg_insert(_KEYS)
                .values(
                    tenant_id=tenant_id,
                    key=key,
                    request_fingerprint=request_fingerprint,
                    state="processing",
                    created_at=now,
                    expires_at=now + timedelta(seconds=ttl_s),
                )
                .on_conflict_do_nothing(index_elements=[c.tenant_id, c.key])
                .returning(c.key)
            )
            if inserted is not None:
                return None
            # READ COMMITTED: this statement sees the row the conflict waited for.
            row = session.execute(
                select(
                    c.request_fingerprint, c.state, c.status_code, c.response_body, c.headers
                ).where(*this_key)
            ).one_or_none()
        if row is None:
            continue
        if row.request_fingerprint != request_fingerprint:
            raise IdempotencyKeyReused()
        if row.state != "done":
            raise IdempotencyKeyInUse()
        return StoredResponse(row.status_code, dict(row.response_body), dict(row.headers or {}))
    raise IdempotencyKeyInUse()


def complete(
    *,
    session_factory: Callable[[], Session],
    tenant_id: uuid.UUID,
    key: str,
    response: StoredResponse,
) -> None:
    """Store the answer of the request that claimed the key. Commits."""
    c = _KEYS.c
    with session_factory() as session, session.begin():
        session.execute(
            update(_KEYS)
            .where(c.tenant_id == tenant_id, c.key == key, c.state == "processing")
            .values(
                state="done",
                status_code=response.status_code,
                response_body=response.body,
                headers=response.headers,
            )
        )


def release(*, session_factory: Callable[[], Session], tenant_id: uuid.UUID, key: str) -> None:
    """Forget a claimed key whose request failed, so that a retry may run. Commits."""
    c = _KEYS.c
    with session_factory() as session, session.begin():
        session.execute(
            delete(_KEYS).where(c.tenant_id == tenant_id, c.key == key, c.state == "processing")
        )


def purge_expired(*, session_factory: Callable[[], Session], now: datetime | None = None) -> int:
    """Delete expired keys; how many. Commits."""
    c = _KEYS.c
    with session_factory() as session, session.begin():
        result = session.execute(delete(_KEYS).where(c.expires_at <= (now or utcnow())))
        return int(getattr(result, "rowcount", 0) or 0)
