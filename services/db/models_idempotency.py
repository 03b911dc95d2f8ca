"""Idempotency keys: the first answer to a request, kept for its retries.

A row is claimed (``processing``) before the request's work starts, in its own
committed transaction, so that a concurrent twin finds it and answers 409; it
becomes ``done`` with the response once the work is committed.
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final, Literal, get_args

from sqlalchemy import CheckConstraint, ForeignKey, Index
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base
from services.db.models import utcnow

IdempotencyState = Literal["processing", "done"]
IDEMPOTENCY_STATES: Final[tuple[str, ...]] = get_args(IdempotencyState)


class IdempotencyKeyRow(Base):
    __tablename__ = "idempotency_keys"
    __table_args__ = (
        CheckConstraint(
            "state IN ({})".format(", ".join(f"'{s}'" for s in IDEMPOTENCY_STATES)),
            name="state",
        ),
        Index(None, "expires_at"),
    )

    tenant_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("tenants.id", ondelete="CASCADE"), primary_key=True
    )
    key: Mapped[str] = mapped_column(primary_key=True)
    # "POST /v1/comparisons sha256:<hex>": what the key was first used for.
    request_fingerprint: Mapped[str]
    state: Mapped[str]
    status_code: Mapped[int | None]
    response_body: Mapped[dict[str, Any] | None]
    headers: Mapped[dict[str, Any] | None]  # the response headers a replay repeats (Location)
    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[datetime]
