"""``/v1/webhooks``: the endpoints a tenant registers for events, their secrets and deliveries.

A secret is shown once: in the answer that creates it (registration or
rotation). URLs pass the SSRF guard here and again before every send.
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final

from fastapi import APIRouter, Query, Response
from pydantic import AnyHttpUrl, BaseModel, ConfigDict, Field

from api.deps import SessionDep, SettingsDep, TenantDep
from api.problems import MEDIA_TYPE
from services.db.models_webhooks import WebhookAttemptRow, WebhookDeliveryRow, WebhookEndpointRow
from services.text import StoredStr
from services.webhooks import (
    AllowList,
    callback_secret,
    create_endpoint,
    delete_endpoint,
    get_endpoint,
    list_deliveries,
    list_endpoints,
    rotate_secret,
)
from services.webhooks.endpoints import EVENT_TYPES

router = APIRouter(prefix="/v1/webhooks", tags=["webhooks"])

_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}


class WebhookCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    url: AnyHttpUrl = Field(max_length=2048)
    event_types: list[StoredStr] = Field(
        min_length=1, description=f"any of {', '.join(EVENT_TYPES)}", examples=[list(EVENT_TYPES)]
    )


class Webhook(BaseModel):
    id: uuid.UUID
    url: str
    event_types: list[str]
    disabled_at: datetime | None
    disabled_reason: str | None
    created_at: datetime

    @classmethod
    def of(cls, row: WebhookEndpointRow) -> Webhook:
        return cls(
            id=row.id,
            url=row.url,
            event_types=row.event_types,
            disabled_at=row.disabled_at,
            disabled_reason=row.disabled_reason,
            created_at=row.created_at,
        )


class WebhookWithSecret(Webhook):
    secret: str = Field(description="whsec_...: shown only in this answer; keep it")

    @classmethod
    def with_secret(cls, row: WebhookEndpointRow) -> WebhookWithSecret:
        return cls(**Webhook.of(row).model_dump(), secret=row.secret)


class WebhookList(BaseModel):
    items: list[Webhook]


class Attempt(BaseModel):
    attempted_at: datetime
    status_code: int | None
    duration_ms: float
    error: str | None

    @classmethod
    def of(cls, row: WebhookAttemptRow) -> Attempt:
        return cls(
            attempted_at=row.attempted_at,
            status_code=row.status_code,
            duration_ms=row.duration_ms,
            error=row.error,
        )


class Delivery(BaseModel):
    id: uuid.UUID
    msg_id: str
    event_type: str
    status: str
    attempts: int
    next_attempt_at: datetime | None
    created_at: datetime
    delivered_at: datetime | None
    payload: dict[str, Any]
    attempt_log: list[Attempt]

    @classmethod
    def of(cls, row: WebhookDeliveryRow, attempts: list[WebhookAttemptRow]) -> Delivery:
        return cls(
            id=row.id,
            msg_id=row.msg_id,
            event_type=row.event_type,
            status=row.status,
            attempts=row.attempts,
            next_attempt_at=row.next_attempt_at,
            created_at=row.created_at,
            delivered_at=row.delivered_at,
            payload=row.payload,
            attempt_log=[Attempt.of(a) for a in attempts],
        )


class DeliveryList(BaseModel):
    items: list[Delivery]


@router.post("", status_code=201, responses={422: _PROBLEM})
def register_webhook(
    body: WebhookCreate, session: SessionDep, settings: SettingsDep, tenant_id: TenantDep
) -> WebhookWithSecret:
    # A sync endpoint: the SSRF guard resolves the host, which blocks (in the threadpool).
    row = create_endpoint(
        session=session,
        tenant_id=tenant_id,
        url=str(body.url),
        event_types=body.event_types,
        allow=AllowList.parse(settings.webhook_allow_hosts),
    )
    session.commit()
    return WebhookWithSecret.with_secret(row)


class CallbackSecret(BaseModel):
    secret: str


@router.get("/callback-secret")
def read_callback_secret(session: SessionDep, tenant_id: TenantDep) -> CallbackSecret:
    """The secret that signs deliveries to comparisons' `callback_url` (made on first use)."""
    secret = callback_secret(session=session, tenant_id=tenant_id)
    session.commit()
    return CallbackSecret(secret=secret)


@router.get("")
def list_webhooks(session: SessionDep, tenant_id: TenantDep) -> WebhookList:
    rows = list_endpoints(session=session, tenant_id=tenant_id)
    return WebhookList(items=[Webhook.of(row) for row in rows])


@router.get("/{webhook_id}", responses={404: _PROBLEM})
def read_webhook(webhook_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep) -> Webhook:
    return Webhook.of(get_endpoint(session=session, tenant_id=tenant_id, endpoint_id=webhook_id))


@router.delete("/{webhook_id}", status_code=204, responses={404: _PROBLEM})
def remove_webhook(webhook_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep) -> Response:
    delete_endpoint(session=session, tenant_id=tenant_id, endpoint_id=webhook_id)
    session.commit()
    return Response(status_code=204)


@router.post("/{webhook_id}/rotate-secret", responses={404: _PROBLEM})
def rotate_webhook_secret(
    webhook_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep
) -> WebhookWithSecret:
    row = rotate_secret(session=session, tenant_id=tenant_id, endpoint_id=webhook_id)
    session.commit()
    return WebhookWithSecret.with_secret(row)


@router.get("/{webhook_id}/deliveries", responses={404: _PROBLEM})
def read_deliveries(
    webhook_id: uuid.UUID,
    session: SessionDep,
    tenant_id: TenantDep,
    limit: int = Query(default=50, ge=1, le=200),
) -> DeliveryList:
    rows = list_deliveries(
        session=session, tenant_id=tenant_id, endpoint_id=webhook_id, limit=limit
    )
    return DeliveryList(items=[Delivery.of(row, attempts) for row, attempts in rows])
