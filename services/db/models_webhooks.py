"""Webhook endpoints, the deliveries owed to them and every attempt at one.

A delivery row is the job: ``status`` and ``next_attempt_at`` are the retry
schedule, scanned by ``(status, next_attempt_at)`` and claimed with
``FOR UPDATE SKIP LOCKED``; nothing waits in a Celery countdown.
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final, Literal, get_args

from sqlalchemy import CheckConstraint, ForeignKey, Index, Text, func, text
from sqlalchemy.dialects.postgresql import ARRAY
from sqlalchemy.orm import Mapped, mapped_column

from services.db.base import Base
from services.db.models import utcnow

DeliveryStatus = Literal["pending", "delivered", "failed", "dead"]
DELIVERY_STATUSES: Final[tuple[str, ...]] = get_args(DeliveryStatus)


class WebhookEndpointRow(Base):
    """A URL a tenant registered for some event types, with its signing secret."""

    __tablename__ = "webhook_endpoints"
    __table_args__ = (Index(None, "tenant_id", "created_at", "id"),)

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    tenant_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("tenants.id"))
    url: Mapped[str]
    event_types: Mapped[list[str]] = mapped_column(ARRAY(Text))
    secret: Mapped[str]  # whsec_...; shown to the client once, at creation or rotation
    # [{"secret": "whsec_...", "expires_at": iso}]: still signed with until they expire.
    previous_secrets: Mapped[list[Any]] = mapped_column(
        default=list, server_default=text("'[]'::jsonb")
    )
    disabled_at: Mapped[datetime | None]
    disabled_reason: Mapped[str | None]
    created_at: Mapped[datetime] = mapped_column(default=utcnow, server_default=func.now())


class WebhookDeliveryRow(Base):
    """One event owed to one URL (an endpoint's, or a comparison's callback_url)."""

    __tablename__ = "webhook_deliveries"
    __table_args__ = (
        CheckConstraint(
            "status IN ({})".format(", ".join(f"'{s}'" for s in DELIVERY_STATUSES)),
            name="status",
        ),
        Index(None, "status", "next_attempt_at"),
        Index(None, "endpoint_id", "created_at"),
    )

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    tenant_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("tenants.id"))
    # None for a comparison's callback_url (signed with no secret of its own: see signing.py).
    endpoint_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("webhook_endpoints.id", ondelete="CASCADE")
    )
    url: Mapped[str]
    event_type: Mapped[str]
    payload: Mapped[dict[str, Any]]
    msg_id: Mapped[str]  # the webhook-id header, the same on every retry
    status: Mapped[str] = mapped_column(default="pending", server_default="pending")
    attempts: Mapped[int] = mapped_column(default=0, server_default="0")
    next_attempt_at: Mapped[datetime | None] = mapped_column(
        default=utcnow, server_default=func.now()
    )
    created_at: Mapped[datetime] = mapped_column(default=utcnow, server_default=func.now())
    delivered_at: Mapped[datetime | None]


class WebhookAttemptRow(Base):
    """One HTTP request of a delivery: what came back, how long it took, what went wrong."""

    __tablename__ = "webhook_attempts"

    id: Mapped[uuid.UUID] = mapped_column(primary_key=True, default=uuid.uuid4)
    delivery_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("webhook_deliveries.id", ondelete="CASCADE"), index=True
    )
    attempted_at: Mapped[datetime] = mapped_column(default=utcnow, server_default=func.now())
    status_code: Mapped[int | None]
    duration_ms: Mapped[float]
    error: Mapped[str | None]
