"""Erasing a subject also forgets the answers kept for Idempotency-Key replays that name it,
and takes the name out of webhook deliveries and their attempts."""

from __future__ import annotations

import uuid
from datetime import timedelta

from sqlalchemy import select
from sqlalchemy.orm import Session

from services.db.models import DEFAULT_TENANT_ID, utcnow
from services.db.models_idempotency import IdempotencyKeyRow
from services.db.models_webhooks import WebhookAttemptRow, WebhookDeliveryRow
from services.erasure import REDACTED, erase_subject


def _stored_answer(session: Session, key: str, subject: str) -> None:
    session.add(
        IdempotencyKeyRow(
            tenant_id=DEFAULT_TENANT_ID,
            key=key,
            request_fingerprint="POST /v1/recordings sha256:0",
            state="done",
            status_code=201,
            response_body={"id": key, "subject": subject},
            headers={},
            expires_at=utcnow() + timedelta(hours=1),
        )
    )
    session.flush()


def test_erasing_a_subject_deletes_stored_answers_that_name_it(session: Session) -> None:
    _stored_answer(session, "upload-anna", "Anna Kowalska")
    _stored_answer(session, "upload-ben", "Ben")
    erase_subject(session=session, tenant_id=DEFAULT_TENANT_ID, subject="Anna Kowalska")
    left = session.scalars(select(IdempotencyKeyRow.key)).all()
    assert "upload-anna" not in left
    assert "upload-ben" in left


def test_erasing_a_subject_redacts_webhook_urls_payloads_and_attempt_errors(
    session: Session,
) -> None:
    def delivery(url: str, message: str, error: str) -> uuid.UUID:
        row = WebhookDeliveryRow(
            tenant_id=DEFAULT_TENANT_ID,
            url=url,
            event_type="comparison.failed",
            payload={"data": {"error": {"message": message}}},
            msg_id=f"msg_{uuid.uuid4().hex}",
            status="dead",
        )
        session.add(row)
        session.flush()
        session.add(WebhookAttemptRow(delivery_id=row.id, duration_ms=1.0, error=error))
        return row.id

    named = delivery(
        "http://192.0.2.1/hooks/Anna-Kowalska",
        "no 'Anna Kowalska' events",
        "POST http://192.0.2.1/hooks/Anna-Kowalska: connection refused (Anna Kowalska)",
    )
    other = delivery("http://192.0.2.1/hooks/ben", "no 'Ben' events", "connection refused")
    session.flush()

    erase_subject(session=session, tenant_id=DEFAULT_TENANT_ID, subject="Anna Kowalska")
    session.flush()
    session.expire_all()

    rows = {row.id: row for row in session.scalars(select(WebhookDeliveryRow))}
    errors = {a.delivery_id: a.error for a in session.scalars(select(WebhookAttemptRow))}
    assert rows[named].payload == {"data": {"error": {"message": f"no '{REDACTED}' events"}}}
    assert "Anna Kowalska" not in (errors[named] or "")
    assert REDACTED in (errors[named] or "")
    # The bystander's delivery and attempt are as they were.
    assert rows[other].url == "http://192.0.2.1/hooks/ben"
    assert rows[other].payload == {"data": {"error": {"message": "no 'Ben' events"}}}
    assert errors[other] == "connection refused"
