"""The message the API pushes onto Redis itself is the one Celery's producer would push.

``broker.queue.task_message`` builds Celery's protocol-2 message in kombu's
Redis envelope without kombu (the API's publish is one script in Redis, from
its event loop: ``broker.drain``). Compared here with what ``send_task`` really writes, on a real
redis-server, so that a Celery or kombu upgrade that changes the format
fails this test rather than the queue. That a real worker runs it is shown
by every end-to-end comparison test.
"""

from __future__ import annotations

import asyncio
import base64
import json
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import redis
import redis.asyncio

from broker.drain import publish_comparison_now
from broker.queue import (
    DRAIN_TASK,
    INTERACTIVE_QUEUE,
    RUN_COMPARISON_TASK,
    make_celery,
    publish_comparison,
    task_message,
)
from devstack.servers import free_port, start_redis

# Per message: ids, and who sent it from where.
_OWN = {"id", "root_id", "origin", "correlation_id", "delivery_tag", "reply_to"}


@pytest.fixture
def redis_url(tmp_path: Path) -> Iterator[str]:
    handle = start_redis(tmp_path, port=free_port())
    try:
        yield handle.url
    finally:
        handle.stop()


def _pushed(url: str) -> dict[str, Any]:
    client = redis.Redis.from_url(url)
    raw = client.rpop(INTERACTIVE_QUEUE)
    client.close()
    assert isinstance(raw, bytes)
    message: dict[str, Any] = json.loads(raw)
    return message


def _shape(message: dict[str, Any]) -> dict[str, Any]:
    """The message without what differs between any two messages."""
    headers = {k: v for k, v in message["headers"].items() if k not in _OWN}
    properties = {k: v for k, v in message["properties"].items() if k not in _OWN}
    body = json.loads(base64.b64decode(message["body"]))
    rest = {k: v for k, v in message.items() if k not in {"headers", "properties", "body"}}
    return {**rest, "headers": headers, "properties": properties, "body": body}


def test_the_message_built_directly_is_what_celery_would_push_for_the_same_comparison(
    redis_url: str,
) -> None:
    comparison_id = uuid.uuid4()
    app = make_celery(redis_url, visibility_timeout_s=3700, task_time_limit_s=600)
    publish_comparison(app, comparison_id)
    by_celery = _pushed(redis_url)
    app.close()

    client = redis.Redis.from_url(redis_url)
    client.lpush(
        INTERACTIVE_QUEUE,
        task_message(RUN_COMPARISON_TASK, [str(comparison_id)], INTERACTIVE_QUEUE),
    )
    client.close()
    by_api = _pushed(redis_url)

    assert _shape(by_api) == _shape(by_celery)
    assert by_api["headers"]["task"] == RUN_COMPARISON_TASK
    assert json.loads(base64.b64decode(by_api["body"]))[0] == [str(comparison_id)]
    # Its own ids, the same task id where Celery repeats it.
    assert by_api["headers"]["id"] == by_api["headers"]["root_id"]
    assert by_api["headers"]["id"] == by_api["properties"]["correlation_id"]
    assert by_api["headers"]["id"] != by_celery["headers"]["id"]


def test_the_drain_the_api_publishes_is_what_celery_would_push_for_that_task(
    redis_url: str,
) -> None:
    async def push() -> None:
        client = redis.asyncio.Redis.from_url(redis_url)
        published = await publish_comparison_now(client, uuid.uuid4(), slots=1, slot_ttl_s=60.0)
        assert published, "no drain held the one slot"
        await client.aclose()

    asyncio.run(push())
    by_api = _pushed(redis_url)
    token = json.loads(base64.b64decode(by_api["body"]))[0][0]

    app = make_celery(redis_url, visibility_timeout_s=3700, task_time_limit_s=600)
    app.send_task(DRAIN_TASK, args=[token])
    by_celery = _pushed(redis_url)
    app.close()

    assert _shape(by_api) == _shape(by_celery)
    assert by_api["headers"]["task"] == DRAIN_TASK
