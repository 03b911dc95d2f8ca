"""What the API and the worker agree on about the queue: names and Celery's config.

The API holds a Celery *client* built here and sends tasks by name, so it never
imports ``worker``; the worker builds its app with the same function.

Why each setting (see Celery's task and Redis guides):

* ``task_acks_late`` with ``worker_prefetch_multiplier=1``: a message is
  acknowledged after the task ran, so a worker that dies mid-task leaves it to
  be redelivered, and no worker hoards messages another could run. This needs
  idempotent tasks: ``run_comparison`` checks the row's state first and
  upserts its result.
* The Redis visibility timeout must exceed every task's time limit, or Redis
  hands a still-running task to a second worker. ``Settings`` validates it.
* ``task_reject_on_worker_lost`` stays off: a child killed by the hard time
  limit would otherwise be redelivered and killed again, forever. The soft
  limit, a little earlier, raises inside the task so that the comparison is
  marked failed; a row left ``running`` by a hard kill is the sweeper's to find.
* No result backend: results live in PostgreSQL, the row is the source of truth.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import uuid
from collections.abc import Sequence
from typing import Any, Final

import redis
from celery import Celery

RUN_COMPARISON_TASK: Final = "c3dsim.run_comparison"
RUN_BATCH_ITEM_TASK: Final = "c3dsim.run_batch_item"
# broker.drain: runs the API's interactive comparisons, many per message.
DRAIN_TASK: Final = "c3dsim.drain_interactive"
INTERACTIVE_QUEUE: Final = "interactive"
BATCH_QUEUE: Final = "batch"
# Every queue the service uses, for whatever looks at all of them (the
# queue-depth metrics); a queue nobody published to yet reads as empty.
QUEUES: Final[tuple[str, ...]] = (INTERACTIVE_QUEUE, BATCH_QUEUE)
# Redis pub/sub: the worker publishes a comparison's id here once its final
# status is committed, to wake API requests waiting on it (a hint, not a queue).
FINISHED_CHANNEL: Final = "c3dsim:comparisons:finished"

# Publishing happens while a client waits for its 202: with Redis down, give up
# after a fraction of a second instead of kombu's default of several seconds.
_PUBLISH_RETRY_POLICY: Final = {
    "max_retries": 2,
    "interval_start": 0.0,
    "interval_step": 0.1,
    "interval_max": 0.2,
}
_SOFT_LIMIT_MARGIN_S: Final = 10


def soft_time_limit(time_limit_s: float) -> float:
    """The soft limit that goes with a hard one: early enough to record the failure."""
    return max(1, time_limit_s - _SOFT_LIMIT_MARGIN_S)


def make_celery(
    broker_url: str,
    *,
    visibility_timeout_s: int,
    task_time_limit_s: int,
    name: str = "c3dsim",
) -> Celery:
    """A Celery app configured the way both the API's client and the worker need."""
    if visibility_timeout_s <= task_time_limit_s:
        raise ValueError(
            f"the visibility timeout ({visibility_timeout_s} s) must exceed the task "
            f"time limit ({task_time_limit_s} s), or Redis redelivers running tasks"
        )
    app = Celery(name, broker=broker_url, set_as_current=False)
    app.conf.update(
        # kombu's Redis transport, minus a crash on a lost connection (see there).
        broker_transport="broker.transport:Transport",
        task_acks_late=True,
        task_reject_on_worker_lost=False,
        worker_prefetch_multiplier=1,
        result_backend=None,
        task_ignore_result=True,
        task_store_errors_even_if_ignored=False,
        task_time_limit=task_time_limit_s,
        task_soft_time_limit=soft_time_limit(task_time_limit_s),
        task_serializer="json",
        accept_content=["json"],
        task_default_queue=INTERACTIVE_QUEUE,
        task_routes={
            RUN_COMPARISON_TASK: {"queue": INTERACTIVE_QUEUE},
            DRAIN_TASK: {"queue": INTERACTIVE_QUEUE},
            RUN_BATCH_ITEM_TASK: {"queue": BATCH_QUEUE},
        },
        task_publish_retry_policy=_PUBLISH_RETRY_POLICY,
        broker_transport_options={
            "visibility_timeout": visibility_timeout_s,
            # A worker consuming several queues asks Redis (BRPOP) for them in
            # the order given to --queues, every time: "interactive" before
            # "batch". kombu's default, round_robin, rotates that order, so a
            # long batch would take every other free slot from interactive work.
            "queue_order_strategy": "priority",
            "socket_connect_timeout": 2,
        },
        broker_connection_retry_on_startup=True,
        broker_connection_timeout=2,
        worker_send_task_events=False,
        worker_hijack_root_logger=False,
        enable_utc=True,
    )
    return app


def publish_comparison(celery_app: Celery, comparison_id: uuid.UUID | str) -> None:
    """Queue the comparison for a worker. Call only after the row is committed.

    Raises whatever kombu raises when the broker cannot be reached.
    """
    celery_app.send_task(
        RUN_COMPARISON_TASK,
        args=[str(comparison_id)],
        queue=INTERACTIVE_QUEUE,
        retry=True,
        retry_policy=_PUBLISH_RETRY_POLICY,
    )


# Celery's message protocol 2 in kombu's Redis envelope: what send_task LPUSHes
# onto the queue's list (tests/broker checks the two stay alike).
_EMBED: Final = {"callbacks": None, "errbacks": None, "chain": None, "chord": None}
_ORIGIN: Final = f"{os.getpid()}@{socket.gethostname()}"


def task_message(task: str, args: Sequence[str], queue: str) -> bytes:
    """The bytes ``send_task(task, args, queue=queue)`` pushes onto Redis, built directly.

    Celery's producer costs about a millisecond of CPU per message in the
    API (kombu's connection pool, its retry wrapper, the message object);
    these are the same bytes for a fraction of that.
    """
    task_id = str(uuid.uuid4())
    body = json.dumps([list(args), {}, _EMBED]).encode()
    message: dict[str, Any] = {
        "body": base64.b64encode(body).decode(),
        "content-encoding": "utf-8",
        "content-type": "application/json",
        "headers": {
            "lang": "py",
            "task": task,
            "id": task_id,
            "shadow": None,
            "eta": None,
            "expires": None,
            "group": None,
            "group_index": None,
            "retries": 0,
            "timelimit": [None, None],
            "root_id": task_id,
            "parent_id": None,
            "argsrepr": repr(list(args)),
            "kwargsrepr": "{}",
            "origin": _ORIGIN,
            "ignore_result": None,
            "replaced_task_nesting": 0,
            "stamped_headers": None,
            "stamps": {},
        },
        "properties": {
            "correlation_id": task_id,
            "reply_to": "",
            "delivery_mode": 2,
            "delivery_info": {"exchange": "", "routing_key": queue},
            "priority": 0,
            "body_encoding": "base64",
            "delivery_tag": str(uuid.uuid4()),
        },
    }
    return json.dumps(message).encode()


def publish_batch_items(celery_app: Celery, item_ids: Sequence[uuid.UUID | str]) -> None:
    """Queue batch items on the batch queue, over one broker connection. After the commit.

    One message per item (the sweeper re-publishes single items); the shared
    producer saves a connection checkout per message, which is most of the
    cost of publishing thousands. Raises what kombu raises if Redis is down.
    """
    with celery_app.producer_or_acquire() as producer:
        for item_id in item_ids:
            celery_app.send_task(
                RUN_BATCH_ITEM_TASK,
                args=[str(item_id)],
                queue=BATCH_QUEUE,
                producer=producer,
                retry=True,
                retry_policy=_PUBLISH_RETRY_POLICY,
            )


def announce_finished(client: redis.Redis, comparison_id: uuid.UUID | str) -> None:
    """Tell waiting API requests the comparison has a final status (committed already)."""
    client.publish(FINISHED_CHANNEL, str(comparison_id))


__all__ = [
    "BATCH_QUEUE",
    "DRAIN_TASK",
    "FINISHED_CHANNEL",
    "INTERACTIVE_QUEUE",
    "QUEUES",
    "RUN_BATCH_ITEM_TASK",
    "RUN_COMPARISON_TASK",
    "announce_finished",
    "make_celery",
    "publish_batch_items",
    "publish_comparison",
    "soft_time_limit",
    "task_message",
]
