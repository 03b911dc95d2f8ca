"""Embedded-IPv4 targets forced past registration are refused when they would be sent.

Endpoint rows are inserted directly (as if registered while an allow-list
admitted them); the sender runs against the run's real PostgreSQL.
"""

from __future__ import annotations

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from services.db.models import DEFAULT_TENANT_ID
from services.db.models_webhooks import WebhookAttemptRow, WebhookDeliveryRow, WebhookEndpointRow
from services.webhooks import AllowList
from services.webhooks.events import enqueue_event
from services.webhooks.signing import new_secret
from tests.webhooks.receiver import receiving
from tests.webhooks.test_delivery import _payload
from worker.webhook_delivery import DeliveryPolicy, deliver_due

pytestmark = pytest.mark.timeout(60)

EVENT = "comparison.succeeded"


def test_deliveries_to_embedded_loopback_addresses_are_refused_at_send_time(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(200) as receiver:
        port = receiver.port
        urls = [
            f"http://[64:ff9b::7f00:1]:{port}/hook",
            f"http://[2002:7f00:1::]:{port}/hook",
            f"http://[::127.0.0.1]:{port}/hook",
            f"http://[::ffff:7f00:1]:{port}/hook",
            # A name whose address changed since registration (DNS rebinding).
            f"http://rebound.example:{port}/hook",
        ]
        with session_factory() as session, session.begin():
            for url in urls:
                session.add(
                    WebhookEndpointRow(
                        tenant_id=DEFAULT_TENANT_ID,
                        url=url,
                        event_types=[EVENT],
                        secret=new_secret(),
                        previous_secrets=[],
                    )
                )
            session.flush()
            enqueue_event(
                session=session, tenant_id=DEFAULT_TENANT_ID, event_type=EVENT, payload=_payload()
            )

        def resolve(host: str, port: int) -> list[str]:
            return ["64:ff9b::a9fe:a9fe"] if host == "rebound.example" else [host]

        policy = DeliveryPolicy(
            timeout_s=5.0, max_attempts=3, allow=AllowList(), backoff_base_s=0.0, resolve=resolve
        )
        attempted = deliver_due(session_factory=session_factory, policy=policy)
        assert attempted == len(urls)
        assert receiver.requests == []
    with session_factory() as session:
        deliveries = list(session.scalars(select(WebhookDeliveryRow)))
        errors = sorted(a.error or "" for a in session.scalars(select(WebhookAttemptRow)))
    assert len(deliveries) == len(urls)
    assert len(errors) == len(urls)
    assert all(e.startswith("refused:") and "non-public" in e for e in errors), errors
    assert sum("169.254.169.254" in e for e in errors) == 1
    assert sum("127.0.0.1" in e for e in errors) == 4
