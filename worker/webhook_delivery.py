"""Sending due deliveries: the worker's side, never the request's.

The schedule is the ``webhook_deliveries`` table. ``deliver_due`` claims one
due row at a time with ``FOR UPDATE SKIP LOCKED`` (so any number of workers
share the work without sending a delivery twice at once), leases it by moving
``next_attempt_at`` past the request's timeout and commits; the HTTP request
runs outside any transaction, then the attempt and the outcome are written.
A worker that dies mid-request leaves the lease to expire, and the delivery
is tried again (receivers deduplicate on ``webhook-id``, which never changes).

Outcomes: 2xx delivered; 5xx, 429, timeouts and network errors retried with
exponential backoff and full jitter (``Retry-After`` honoured) until
``max_attempts``, then ``dead``; 410 disables the endpoint; any other status,
redirects included (they are not followed), ``failed`` at once.
"""

from __future__ import annotations

import email.utils
import json
import logging
import random
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from typing import Final

import httpx
from sqlalchemy import select, update
from sqlalchemy.orm import Session

from services.db.models import utcnow
from services.db.models_webhooks import WebhookAttemptRow, WebhookDeliveryRow, WebhookEndpointRow
from services.settings import Settings
from services.webhooks.endpoints import callback_secret, signing_secrets
from services.webhooks.signing import signed_headers
from services.webhooks.ssrf import (
    AllowList,
    Resolver,
    SafeTarget,
    UnsafeURL,
    check_url,
    system_resolver,
)

log = logging.getLogger("c3dsim.webhooks")

_LEASE_MARGIN: Final = timedelta(seconds=30)
_USER_AGENT: Final = "c3dsim-webhooks/1"


@dataclass(frozen=True, slots=True)
class DeliveryPolicy:
    timeout_s: float
    max_attempts: int
    allow: AllowList
    backoff_base_s: float = 5.0  # the first retry waits up to this, each next one twice as long
    backoff_cap_s: float = 6 * 3600.0
    resolve: Resolver = system_resolver
    jitter: Callable[[float], float] = field(default=lambda ceiling: random.uniform(0, ceiling))

    @classmethod
    def from_settings(cls, settings: Settings, **overrides: object) -> DeliveryPolicy:
        return cls(
            timeout_s=settings.webhook_timeout_s,
            max_attempts=settings.webhook_max_attempts,
            allow=AllowList.parse(settings.webhook_allow_hosts),
            **overrides,  # type: ignore[arg-type]
        )

    def backoff(self, attempts: int) -> timedelta:
        """Full jitter: uniform in [0, min(cap, base * 2**(attempts - 1))]."""
        ceiling = min(self.backoff_cap_s, self.backoff_base_s * 2 ** max(0, attempts - 1))
        return timedelta(seconds=self.jitter(ceiling))


@dataclass(frozen=True, slots=True)
class _Claimed:
    id: uuid.UUID
    url: str
    msg_id: str
    body: bytes
    attempts: int
    endpoint_id: uuid.UUID | None
    secrets: list[str]


@dataclass(frozen=True, slots=True)
class Outcome:
    status_code: int | None
    error: str | None
    duration_ms: float
    retry_after_s: float | None = None


def deliver_due(
    *,
    session_factory: Callable[[], Session],
    policy: DeliveryPolicy,
    limit: int = 50,
    now: Callable[[], datetime] = utcnow,
    transport: httpx.BaseTransport | None = None,
    time_budget_s: float | None = None,
) -> int:
    """Attempt up to ``limit`` due deliveries, one at a time; returns how many were attempted.

    ``time_budget_s``: claim no new delivery after that long (a task must end
    within its time limit; what is left stays due for the next scan).
    """
    done = 0
    stop_at = None if time_budget_s is None else time.monotonic() + time_budget_s
    with httpx.Client(
        timeout=policy.timeout_s, follow_redirects=False, transport=transport, trust_env=False
    ) as client:
        while done < limit and (stop_at is None or time.monotonic() < stop_at):
            claimed = _claim(session_factory, policy, now())
            if claimed is None:
                break
            outcome = _send(client, claimed, policy, now())
            _record(session_factory, policy, claimed, outcome, now())
            done += 1
    return done


def any_due(*, session: Session, now: datetime | None = None) -> bool:
    """Whether some delivery is waiting to be attempted (the periodic job's cheap look)."""
    statement = select(WebhookDeliveryRow.id).where(
        WebhookDeliveryRow.status == "pending",
        WebhookDeliveryRow.next_attempt_at <= (now or utcnow()),
    )
    return session.scalar(statement.limit(1)) is not None


def _claim(
    session_factory: Callable[[], Session], policy: DeliveryPolicy, now: datetime
) -> _Claimed | None:
    with session_factory() as session, session.begin():
        while True:
            row = session.scalars(
                select(WebhookDeliveryRow)
                .where(
                    WebhookDeliveryRow.status == "pending",
                    WebhookDeliveryRow.next_attempt_at <= now,
                )
                .order_by(WebhookDeliveryRow.next_attempt_at)
                .limit(1)
                .with_for_update(skip_locked=True)
            ).first()
            if row is None:
                return None
            secrets: list[str] = []
            if row.endpoint_id is not None:
                endpoint = session.get(WebhookEndpointRow, row.endpoint_id)
                if endpoint is None or endpoint.disabled_at is not None:
                    # Disabled after the event was enqueued (a 410 to an earlier one).
                    row.status = "failed"
                    row.next_attempt_at = None
                    session.add(
                        WebhookAttemptRow(
                            delivery_id=row.id, duration_ms=0.0, error="the endpoint is disabled"
                        )
                    )
                    continue
                secrets = signing_secrets(endpoint, now)
            else:
                secrets = [callback_secret(session=session, tenant_id=row.tenant_id)]
            row.attempts += 1
            row.next_attempt_at = now + timedelta(seconds=policy.timeout_s) + _LEASE_MARGIN
            return _Claimed(
                id=row.id,
                url=row.url,
                msg_id=row.msg_id,
                body=json.dumps(row.payload, separators=(",", ":")).encode(),
                attempts=row.attempts,
                endpoint_id=row.endpoint_id,
                secrets=secrets,
            )


def _send(
    client: httpx.Client, claimed: _Claimed, policy: DeliveryPolicy, now: datetime
) -> Outcome:
    started = time.perf_counter()

    def elapsed() -> float:
        return round((time.perf_counter() - started) * 1000.0, 3)

    try:
        # Again at send time: the host may resolve elsewhere than at registration.
        target = check_url(claimed.url, allow=policy.allow, resolve=policy.resolve)
    except UnsafeURL as exc:
        return Outcome(None, f"refused: {exc.message}", elapsed())
    headers = signed_headers(
        secrets_=claimed.secrets, msg_id=claimed.msg_id, timestamp=now, body=claimed.body
    )
    headers["user-agent"] = _USER_AGENT
    try:
        response = client.send(_pinned_request(client, target, headers, claimed.body))
        response.close()
    except httpx.TimeoutException as exc:
        return Outcome(None, f"timeout: {type(exc).__name__}", elapsed())
    except httpx.HTTPError as exc:
        return Outcome(None, f"network error: {type(exc).__name__}: {exc}"[:500], elapsed())
    retry_after = (
        _retry_after_s(response.headers.get("retry-after"), now)
        if response.status_code in (429, 503)
        else None
    )
    return Outcome(response.status_code, None, elapsed(), retry_after)


def _pinned_request(
    client: httpx.Client, target: SafeTarget, headers: dict[str, str], body: bytes
) -> httpx.Request:
    """A request to the checked address, with the URL's Host header and TLS server name.

    Connecting to ``target.address`` rather than the name closes the window
    between the SSRF check and the connection (DNS rebinding).
    """
    original = httpx.URL(target.url)
    pinned = original.copy_with(host=target.address)
    headers = {**headers, "host": original.netloc.decode("ascii")}
    return client.build_request(
        "POST",
        pinned,
        headers=headers,
        content=body,
        extensions={"sni_hostname": target.host},
    )


def _record(
    session_factory: Callable[[], Session],
    policy: DeliveryPolicy,
    claimed: _Claimed,
    outcome: Outcome,
    now: datetime,
) -> None:
    code = outcome.status_code
    values: dict[str, object]
    disable_reason: str | None = None
    if code is not None and 200 <= code < 300:
        values = {"status": "delivered", "delivered_at": now, "next_attempt_at": None}
    elif code == 410:
        values = {"status": "failed", "next_attempt_at": None}
        disable_reason = "the receiver answered 410 Gone"
    elif _retryable(outcome) and claimed.attempts < policy.max_attempts:
        delay = policy.backoff(claimed.attempts)
        if outcome.retry_after_s is not None:
            delay = timedelta(seconds=min(policy.backoff_cap_s, outcome.retry_after_s))
        values = {"status": "pending", "next_attempt_at": now + delay}
    elif _retryable(outcome):
        values = {"status": "dead", "next_attempt_at": None}
    else:
        values = {"status": "failed", "next_attempt_at": None}
    with session_factory() as session, session.begin():
        if session.get(WebhookDeliveryRow, claimed.id, with_for_update=True) is None:
            return  # its endpoint was deleted while the request was out
        session.add(
            WebhookAttemptRow(
                delivery_id=claimed.id,
                attempted_at=now,
                status_code=code,
                duration_ms=outcome.duration_ms,
                error=outcome.error,
            )
        )
        session.execute(
            update(WebhookDeliveryRow).where(WebhookDeliveryRow.id == claimed.id).values(**values)
        )
        if disable_reason is not None and claimed.endpoint_id is not None:
            session.execute(
                update(WebhookEndpointRow)
                .where(
                    WebhookEndpointRow.id == claimed.endpoint_id,
                    WebhookEndpointRow.disabled_at.is_(None),
                )
                .values(disabled_at=now, disabled_reason=disable_reason)
            )
    log.info(
        "webhook attempt",
        extra={
            "delivery_id": str(claimed.id),
            "attempt": claimed.attempts,
            "status_code": code,
            "error": outcome.error,
            "outcome": values["status"],
        },
    )


def _retryable(outcome: Outcome) -> bool:
    code = outcome.status_code
    if code is None:
        # A network error or a timeout; a refusal by the SSRF guard is final.
        return not (outcome.error or "").startswith("refused")
    return code == 429 or code >= 500


def _retry_after_s(value: str | None, now: datetime) -> float | None:
    """``Retry-After`` as seconds from now: delta-seconds or an HTTP date."""
    if not value:
        return None
    value = value.strip()
    if value.isdigit():
        return float(value)
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError):
        return None
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return max(0.0, (when - now).total_seconds())
