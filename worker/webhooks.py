"""The task that sends due webhook deliveries: ``c3dsim.deliver_webhooks()``.

Published after a comparison's final status is committed (a hint: the
deliveries are rows already), and by the periodic job whenever a delivery is
due, which is what drives the retries: their schedule is ``next_attempt_at``
in PostgreSQL, not a Celery countdown.
"""

from __future__ import annotations

import logging
from typing import Final

from broker.queue import INTERACTIVE_QUEUE
from worker.app import celery_app, settings, worker_services
from worker.periodic import PeriodicServices, register
from worker.webhook_delivery import DeliveryPolicy, any_due, deliver_due

log = logging.getLogger("c3dsim.worker.webhooks")

DELIVER_WEBHOOKS_TASK: Final = "c3dsim.deliver_webhooks"


def _deliver() -> int:
    services = worker_services()
    # Leave room for one request in flight at the budget's end.
    budget_s = max(1.0, settings.task_time_limit_s / 2 - settings.webhook_timeout_s)
    return deliver_due(
        session_factory=services.session_factory,
        policy=DeliveryPolicy.from_settings(settings),
        time_budget_s=budget_s,
    )


def publish_deliveries() -> None:
    """Ask a worker to send what is due now (call after the commit that made it due)."""
    celery_app.send_task(DELIVER_WEBHOOKS_TASK, queue=INTERACTIVE_QUEUE)


# Registered by call, not as a decorator: Celery's decorator is untyped.
deliver_webhooks_task = celery_app.task(name=DELIVER_WEBHOOKS_TASK)(_deliver)


def _publish_if_due(services: PeriodicServices) -> None:
    # The periodic thread only looks; the HTTP runs in a pool child, under the
    # task time limit, so a slow receiver never holds up the sweeper.
    with services.session_factory() as session:
        due = any_due(session=session)
    if due:
        services.celery.send_task(DELIVER_WEBHOOKS_TASK, queue=INTERACTIVE_QUEUE)


register("webhooks.deliver_due", settings.sweep_interval_s, _publish_if_due)
