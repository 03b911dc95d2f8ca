"""Sending deliveries to a real receiver on 127.0.0.1 from a real, migrated PostgreSQL.

The schedule is driven with a fake clock (``now``) and a zero backoff where
the waiting itself is not what is tested; the HTTP and the database are real.
"""

from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker
from standardwebhooks import Webhook
from standardwebhooks.webhooks import WebhookVerificationError

from services.db.models import DEFAULT_TENANT_ID, utcnow
from services.db.models_webhooks import WebhookAttemptRow, WebhookDeliveryRow, WebhookEndpointRow
from services.webhooks import (
    AllowList,
    callback_secret,
    create_endpoint,
    rotate_secret,
)
from services.webhooks.events import enqueue_event
from services.webhooks.signing import new_secret, signed_headers
from tests.webhooks.receiver import Receiver, receiving
from worker.webhook_delivery import DeliveryPolicy, _retry_after_s, deliver_due

pytestmark = pytest.mark.timeout(60)

LOOPBACK = AllowList.parse("127.0.0.1")
EVENT = "comparison.succeeded"


def _policy(**overrides: Any) -> DeliveryPolicy:
    fields: dict[str, Any] = {
        "timeout_s": 5.0,
        "max_attempts": 5,
        "allow": LOOPBACK,
        "backoff_base_s": 0.0,
    }
    fields.update(overrides)
    return DeliveryPolicy(**fields)


def _payload() -> dict[str, Any]:
    comparison_id = str(uuid.uuid4())
    return {
        "type": EVENT,
        "timestamp": "2026-12-13T22:00:00Z",
        "data": {
            "comparison_id": comparison_id,
            "status": "succeeded",
            "indicators": {"pearson": 0.98, "mse": 1.5, "rmse": 1.22},
            "error": None,
            "url": f"/v1/comparisons/{comparison_id}",
        },
    }


def _register(factory: sessionmaker[Session], url: str) -> WebhookEndpointRow:
    with factory() as session, session.begin():
        return create_endpoint(
            session=session,
            tenant_id=DEFAULT_TENANT_ID,
            url=url,
            event_types=[EVENT],
            allow=LOOPBACK,
        )


def _enqueue(factory: sessionmaker[Session], callback_url: str | None = None) -> None:
    with factory() as session, session.begin():
        enqueue_event(
            session=session,
            tenant_id=DEFAULT_TENANT_ID,
            event_type=EVENT,
            payload=_payload(),
            callback_url=callback_url,
        )


def _deliveries(factory: sessionmaker[Session]) -> list[WebhookDeliveryRow]:
    with factory() as session:
        return list(
            session.scalars(select(WebhookDeliveryRow).order_by(WebhookDeliveryRow.created_at))
        )


def _attempts(factory: sessionmaker[Session]) -> list[WebhookAttemptRow]:
    with factory() as session:
        return list(
            session.scalars(select(WebhookAttemptRow).order_by(WebhookAttemptRow.attempted_at))
        )


def _endpoint(factory: sessionmaker[Session], endpoint_id: uuid.UUID) -> WebhookEndpointRow:
    with factory() as session:
        row = session.get(WebhookEndpointRow, endpoint_id)
        assert row is not None
        return row


def test_a_receiver_answering_500_500_200_gets_three_signed_deliveries(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(500, 500, 200) as receiver:
        endpoint = _register(session_factory, receiver.url)
        _enqueue(session_factory)
        attempted = deliver_due(session_factory=session_factory, policy=_policy())
    assert attempted == 3
    assert len(receiver.requests) == 3
    verifier = Webhook(endpoint.secret)
    for request in receiver.requests:
        assert verifier.verify(request.body, request.headers)["type"] == EVENT
    assert len({r.headers["webhook-id"] for r in receiver.requests}) == 1  # stable across retries
    (delivery,) = _deliveries(session_factory)
    assert (delivery.status, delivery.attempts) == ("delivered", 3)
    assert delivery.delivered_at is not None
    assert [a.status_code for a in _attempts(session_factory)] == [500, 500, 200]
    assert all(a.duration_ms >= 0 for a in _attempts(session_factory))


def test_a_tampered_body_or_a_stale_timestamp_fails_verification(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(200) as receiver:
        endpoint = _register(session_factory, receiver.url)
        _enqueue(session_factory)
        deliver_due(session_factory=session_factory, policy=_policy())
    (request,) = receiver.requests
    verifier = Webhook(endpoint.secret)
    verifier.verify(request.body, request.headers)
    tampered = request.body.replace(b"0.98", b"0.99")
    assert tampered != request.body
    with pytest.raises(WebhookVerificationError):
        verifier.verify(tampered, request.headers)
    stale = signed_headers(
        secrets_=[endpoint.secret],
        msg_id=request.headers["webhook-id"],
        timestamp=datetime.now(UTC) - timedelta(minutes=10),
        body=request.body,
    )
    with pytest.raises(WebhookVerificationError, match="too old"):
        verifier.verify(request.body, stale)
    with pytest.raises(WebhookVerificationError):  # an old timestamp on a new signature
        verifier.verify(
            request.body, {**request.headers, "webhook-timestamp": stale["webhook-timestamp"]}
        )


def test_after_a_rotation_both_the_old_and_the_new_secret_verify(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(200) as receiver:
        endpoint = _register(session_factory, receiver.url)
        with session_factory() as session, session.begin():
            rotated = rotate_secret(
                session=session, tenant_id=DEFAULT_TENANT_ID, endpoint_id=endpoint.id
            )
        _enqueue(session_factory)
        deliver_due(session_factory=session_factory, policy=_policy())
    (request,) = receiver.requests
    assert rotated.secret != endpoint.secret
    assert len(request.headers["webhook-signature"].split(" ")) == 2
    Webhook(endpoint.secret).verify(request.body, request.headers)
    Webhook(rotated.secret).verify(request.body, request.headers)


def test_a_410_disables_the_endpoint_and_stops_its_deliveries(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(410) as receiver:
        endpoint = _register(session_factory, receiver.url)
        _enqueue(session_factory)
        _enqueue(session_factory)
        deliver_due(session_factory=session_factory, policy=_policy())
        _enqueue(session_factory)  # no longer subscribed: nothing enqueued
        deliver_due(session_factory=session_factory, policy=_policy())
    assert len(receiver.requests) == 1
    disabled = _endpoint(session_factory, endpoint.id)
    assert disabled.disabled_at is not None
    assert "410" in (disabled.disabled_reason or "")
    assert [d.status for d in _deliveries(session_factory)] == ["failed", "failed"]


def test_a_429_with_retry_after_is_retried_no_sooner_than_asked(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving((429, {"Retry-After": "120"}), 200) as receiver:
        _register(session_factory, receiver.url)
        _enqueue(session_factory)
        start = utcnow()
        assert (
            deliver_due(session_factory=session_factory, policy=_policy(), now=lambda: start) == 1
        )
        (waiting,) = _deliveries(session_factory)
        assert waiting.status == "pending"
        assert waiting.next_attempt_at == start + timedelta(seconds=120)
        early = start + timedelta(seconds=119)
        assert (
            deliver_due(session_factory=session_factory, policy=_policy(), now=lambda: early) == 0
        )
        late = start + timedelta(seconds=121)
        assert deliver_due(session_factory=session_factory, policy=_policy(), now=lambda: late) == 1
    assert len(receiver.requests) == 2
    (delivered,) = _deliveries(session_factory)
    assert delivered.status == "delivered"


def test_retry_after_as_an_http_date() -> None:
    now = datetime(2026, 12, 13, 22, 0, 0, tzinfo=UTC)
    assert _retry_after_s("Sun, 13 Dec 2026 22:01:30 GMT", now) == 90.0
    assert _retry_after_s("30", now) == 30.0
    assert _retry_after_s("soon", now) is None


def test_backoff_grows_exponentially_with_full_jitter() -> None:
    policy = _policy(backoff_base_s=2.0, backoff_cap_s=60.0, jitter=lambda ceiling: ceiling)
    assert [policy.backoff(n).total_seconds() for n in (1, 2, 3, 4, 10)] == [2, 4, 8, 16, 60]
    jittered = _policy(backoff_base_s=2.0)
    assert all(0 <= jittered.backoff(3).total_seconds() <= 8 for _ in range(50))


def test_a_receiver_that_keeps_failing_ends_dead_after_the_last_attempt(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(503) as receiver:
        _register(session_factory, receiver.url)
        _enqueue(session_factory)
        deliver_due(session_factory=session_factory, policy=_policy(max_attempts=3))
    assert len(receiver.requests) == 3
    (delivery,) = _deliveries(session_factory)
    assert (delivery.status, delivery.attempts, delivery.next_attempt_at) == ("dead", 3, None)


@pytest.mark.parametrize("status", [302, 400, 404])
def test_a_redirect_or_another_4xx_fails_at_once(
    session_factory: sessionmaker[Session], status: int
) -> None:
    with receiving((status, {"Location": "http://127.0.0.1:1/elsewhere"})) as receiver:
        _register(session_factory, receiver.url)
        _enqueue(session_factory)
        deliver_due(session_factory=session_factory, policy=_policy())
    assert len(receiver.requests) == 1
    (delivery,) = _deliveries(session_factory)
    assert delivery.status == "failed"
    assert [a.status_code for a in _attempts(session_factory)] == [status]


def test_a_network_error_is_stored_and_retried_later(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(200) as receiver:
        closed = receiver.url  # the port is free again once the receiver is gone
    _register(session_factory, closed)
    _enqueue(session_factory)
    start = utcnow()
    policy = _policy(backoff_base_s=10.0, jitter=lambda ceiling: ceiling)
    deliver_due(session_factory=session_factory, policy=policy, now=lambda: start)
    (delivery,) = _deliveries(session_factory)
    assert delivery.status == "pending"
    assert delivery.next_attempt_at == start + timedelta(seconds=10)
    (attempt,) = _attempts(session_factory)
    assert attempt.status_code is None
    assert "network error" in (attempt.error or "")


def test_the_request_goes_to_the_checked_address_with_the_urls_host_header(
    session_factory: sessionmaker[Session],
) -> None:
    # "receiver.test" resolves (through the policy's resolver) to 127.0.0.1 only
    # at the guard: the connection is made to that address, not resolved again.
    def resolve(host: str, port: int) -> list[str]:
        assert host == "receiver.test"
        return ["127.0.0.1"]

    with receiving(200) as receiver:
        url = f"http://receiver.test:{receiver.port}/hook"
        _enqueue(session_factory, callback_url=url)
        deliver_due(session_factory=session_factory, policy=_policy(resolve=resolve))
    (request,) = receiver.requests
    assert request.headers["host"] == f"receiver.test:{receiver.port}"
    assert request.path == "/hook"
    assert json.loads(request.body)["type"] == EVENT
    assert "webhook-id" in request.headers


def test_a_comparison_callback_url_gets_its_own_delivery(
    session_factory: sessionmaker[Session],
) -> None:
    with receiving(200) as hooks, receiving(200) as callback:
        _register(session_factory, hooks.url)
        _enqueue(session_factory, callback_url=callback.url)
        assert deliver_due(session_factory=session_factory, policy=_policy()) == 2
    assert len(hooks.requests) == len(callback.requests) == 1
    assert {d.endpoint_id is None for d in _deliveries(session_factory)} == {True, False}
    # The callback is signed with the tenant's callback secret.
    with session_factory() as session, session.begin():
        secret = callback_secret(session=session, tenant_id=DEFAULT_TENANT_ID)
    received = callback.requests[0]
    Webhook(secret).verify(received.body, received.headers)
    with pytest.raises(WebhookVerificationError):
        Webhook(new_secret()).verify(received.body, received.headers)


def _count(receiver: Receiver) -> int:
    return len(receiver.requests)


def test_with_the_allow_list_off_the_send_time_guard_refuses_internal_callbacks(
    session_factory: sessionmaker[Session],
) -> None:
    # Stored while the allow-list admitted them (or resolving elsewhere then):
    # the guard runs again before each send.
    with receiving(200) as receiver:
        port = receiver.port
        urls = [
            f"http://127.0.0.1:{port}/hook",
            f"http://[::1]:{port}/hook",
            "http://169.254.169.254/latest/meta-data/",
            "http://10.0.0.1/hook",
            f"http://localhost:{port}/hook",
            f"http://[::ffff:127.0.0.1]:{port}/hook",
        ]
        for url in urls:
            _enqueue(session_factory, callback_url=url)
        attempted = deliver_due(session_factory=session_factory, policy=_policy(allow=AllowList()))
        assert attempted == len(urls)
        assert _count(receiver) == 0
    assert {d.status for d in _deliveries(session_factory)} == {"failed"}
    errors = [a.error or "" for a in _attempts(session_factory)]
    assert len(errors) == len(urls)
    assert all(e.startswith("refused:") for e in errors)
