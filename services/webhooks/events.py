"""Turning a finished comparison into deliveries, in the transaction that finishes it.

Written with the status change, a delivery cannot be lost between the commit
and a publish: the task published afterwards only speeds it up; the
periodic scan finds it anyway.
"""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from services.comparison_lifecycle import FINAL
from services.db.models import ComparisonRow, utcnow
from services.db.models_webhooks import WebhookDeliveryRow, WebhookEndpointRow


def result_url(comparison_id: uuid.UUID, public_url: str | None = None) -> str:
    """Where the full result is: absolute under ``public_url`` (C3DSIM_PUBLIC_URL), else a path."""
    path = f"/v1/comparisons/{comparison_id}"
    return public_url.rstrip("/") + path if public_url else path


def comparison_event(
    row: ComparisonRow, *, now: datetime, public_url: str | None = None
) -> tuple[str, dict[str, Any]]:
    event_type = f"comparison.{row.status}"
    error = (
        None if row.error_code is None else {"code": row.error_code, "message": row.error_message}
    )
    payload = {
        "type": event_type,
        "timestamp": now.astimezone(UTC).isoformat().replace("+00:00", "Z"),
        "data": {
            "comparison_id": str(row.id),
            "status": row.status,
            "indicators": {"pearson": row.pearson, "mse": row.mse, "rmse": row.rmse},
            "error": error,
            "url": result_url(row.id, public_url),
        },
    }
    return event_type, payload


def enqueue_event(
    *,
    session: Session,
    tenant_id: uuid.UUID,
    event_type: str,
    payload: dict[str, Any],
    callback_url: str | None = None,
) -> int:
    """One pending delivery per endpoint subscribed to ``event_type`` (and the callback); no commit.

    Returns how many deliveries were added.
    """
    endpoints = session.scalars(
        select(WebhookEndpointRow).where(
            WebhookEndpointRow.tenant_id == tenant_id,
            WebhookEndpointRow.disabled_at.is_(None),
            WebhookEndpointRow.event_types.contains([event_type]),
        )
    )
    targets: list[tuple[uuid.UUID | None, str]] = [(e.id, e.url) for e in endpoints]
    if callback_url:
        targets.append((None, callback_url))
    now = utcnow()
    for endpoint_id, url in targets:
        session.add(
            WebhookDeliveryRow(
                tenant_id=tenant_id,
                endpoint_id=endpoint_id,
                url=url,
                event_type=event_type,
                payload=payload,
                msg_id=f"msg_{uuid.uuid4().hex}",
                next_attempt_at=now,
            )
        )
    session.flush()
    return len(targets)


def enqueue_comparison_deliveries(
    *, session: Session, comparison_id: uuid.UUID, public_url: str | None = None
) -> int:
    """The deliveries of a comparison's final status; call in the transaction that set it."""
    session.flush()
    row = session.get(ComparisonRow, comparison_id, populate_existing=True)
    if row is None or row.status not in FINAL:
        return 0
    event_type, payload = comparison_event(row, now=utcnow(), public_url=public_url)
    return enqueue_event(
        session=session,
        tenant_id=row.tenant_id,
        event_type=event_type,
        payload=payload,
        callback_url=row.callback_url,
    )
