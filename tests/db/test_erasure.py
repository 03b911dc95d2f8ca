"""Erasing a subject also forgets the answers kept for Idempotency-Key replays that name it."""

from __future__ import annotations

from datetime import timedelta

from sqlalchemy import select
from sqlalchemy.orm import Session

from services.db.models import DEFAULT_TENANT_ID, utcnow
from services.db.models_idempotency import IdempotencyKeyRow
from services.erasure import erase_subject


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
