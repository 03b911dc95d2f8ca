"""``Prefer: wait`` on a comparison: one read once it is announced, and nothing missed.

Real PostgreSQL (migrated) and a real redis-server, the real app in process
and no worker: the test plays the worker's part (the final status committed,
then its id announced on the channel the API listens to), so it decides when
a comparison finishes and whether anyone hears of it.
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest
import redis
from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from api.app import create_app
from api.completions import Completions
from broker.queue import FINISHED_CHANNEL, announce_finished
from devstack.servers import RedisHandle, start_postgres, start_redis
from services.comparison_lifecycle import transitions
from services.comparisons import INTERNAL_ERROR
from services.db.migrate import upgrade
from services.db.models import DEFAULT_TENANT_ID
from services.db.session import make_engine, make_session_factory
from services.settings import Settings
from tests.e2e.client import bearer, make_key

pytestmark = pytest.mark.timeout(120)

# A liveness bound, generous; the waits below ask for less than it.
_LIVENESS_S = 20.0


class App:
    def __init__(
        self,
        client: TestClient,
        other_key: str,
        sessions: sessionmaker[Session],
        redis_url: str,
        recording_id: str,
    ) -> None:
        self.client = client
        self.other_key = other_key
        self.sessions = sessions
        self.redis_url = redis_url
        self.recording_id = recording_id

    def ask(self) -> str:
        """A new queued comparison (nobody runs it): its id."""
        pair = {"reference_id": self.recording_id, "candidate_id": self.recording_id}
        created = self.client.post("/v1/comparisons", json=pair)
        assert created.status_code == 202, created.text
        assert created.json()["status"] == "queued"
        return str(created.json()["id"])

    def fail(self, comparison_id: str, *, announce: bool) -> None:
        """What a worker does when a comparison fails: commit the status, then announce it."""
        with self.sessions() as session, session.begin():
            transitions.fail(
                session, uuid.UUID(comparison_id), code=INTERNAL_ERROR, message="played by a test"
            )
        if announce:
            client = redis.Redis.from_url(self.redis_url)
            try:
                announce_finished(client, comparison_id)
            finally:
                client.close()

    def wait(self, comparison_id: str, seconds: float, key: str | None = None) -> httpx.Response:
        headers = {"Prefer": f"wait={seconds:g}"}
        if key is not None:
            headers |= bearer(key)
        answer: httpx.Response = self.client.get(
            f"/v1/comparisons/{comparison_id}", headers=headers
        )
        return answer

    def counting_reads(self, monkeypatch: pytest.MonkeyPatch) -> list[int]:
        """A list that grows by one each time a request takes a connection from the read pool."""
        pool = self.client.app.state.services.reads  # type: ignore[attr-defined]
        taken: list[int] = []
        connection = pool.connection

        @asynccontextmanager
        async def counted() -> AsyncIterator[Any]:
            taken.append(1)
            async with connection() as found:
                yield found

        monkeypatch.setattr(pool, "connection", counted)
        return taken


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory, corpus: Path) -> Iterator[App]:
    base = tmp_path_factory.mktemp("prefer-wait")
    postgres = start_postgres(base)
    redis_server = start_redis(base)
    engine = make_engine(postgres.url)
    try:
        upgrade(postgres.url)
        settings = Settings(
            database_url=postgres.url, redis_url=redis_server.url, data_dir=base / "data"
        )
        key = make_key(postgres.url)
        other_key = make_key(postgres.url, "another-lab")
        with TestClient(
            create_app(settings), raise_server_exceptions=False, headers=bearer(key)
        ) as client:
            sample = corpus / "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d"
            with open(sample, "rb") as file:
                uploaded = client.post("/v1/recordings", files={"file": (sample.name, file)})
            assert uploaded.status_code == 201, uploaded.text
            yield App(
                client,
                other_key,
                make_session_factory(engine),
                redis_server.url,
                uploaded.json()["id"],
            )
    finally:
        engine.dispose()
        redis_server.stop()
        postgres.stop()


def _in_thread(call: Callable[[], httpx.Response]) -> Callable[[], httpx.Response]:
    """Start ``call`` in a thread; the function returned joins it and gives its answer."""
    answers: list[httpx.Response] = []
    thread = threading.Thread(target=lambda: answers.append(call()))
    thread.start()

    def join() -> httpx.Response:
        thread.join(_LIVENESS_S)
        assert answers, "the waiting request never answered"
        return answers[0]

    return join


def test_a_wait_for_a_comparison_just_asked_for_reads_it_once_when_it_is_announced(
    app: App, monkeypatch: pytest.MonkeyPatch
) -> None:
    comparison_id = app.ask()
    reads = app.counting_reads(monkeypatch)
    answer = _in_thread(lambda: app.wait(comparison_id, 15))
    time.sleep(0.5)  # the request is waiting (if it is not yet, it reads the announced row)
    app.fail(comparison_id, announce=True)
    waited = answer()
    assert waited.status_code == 200, waited.text
    assert waited.headers["preference-applied"] == "wait=15"
    body = waited.json()
    assert body["status"] == "failed"
    assert body["error"] == {"code": INTERNAL_ERROR, "message": "played by a test"}
    # Nothing read before the announcement: this process queued it and heard nothing since.
    assert len(reads) == 1


def test_a_finish_nobody_announces_is_still_seen_within_the_wait(app: App) -> None:
    comparison_id = app.ask()
    # As when its recording is deleted while it is queued: failed, and no message.
    app.fail(comparison_id, announce=False)
    began = time.monotonic()
    waited = app.wait(comparison_id, 15)
    assert waited.status_code == 200, waited.text
    assert waited.json()["status"] == "failed"
    assert time.monotonic() - began < _LIVENESS_S


def test_a_wait_on_another_tenants_comparison_answers_404(app: App) -> None:
    comparison_id = app.ask()
    completions: Completions = app.client.app.state.services.completions  # type: ignore[attr-defined]
    assert completions.unfinished(comparison_id, DEFAULT_TENANT_ID)  # the key's tenant
    waited = app.wait(comparison_id, 5, key=app.other_key)
    assert waited.status_code == 404
    assert waited.json()["code"] == "comparison_not_found"


def test_a_comparison_left_queued_is_answered_as_queued_when_the_wait_ends(app: App) -> None:
    comparison_id = app.ask()
    waited = app.wait(comparison_id, 1.5)
    assert waited.status_code == 200, waited.text
    assert waited.headers["preference-applied"] == "wait=1.5"
    assert waited.json()["status"] == "queued"
    assert waited.json()["result"] is None


# The listener on its own: what it may conclude from what it heard.


async def _until(check: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + _LIVENESS_S
    while not check():
        assert time.monotonic() < deadline, what
        await asyncio.sleep(0.01)


def test_the_listener_expects_only_what_nothing_announced_under_its_subscription(
    tmp_path: Path,
) -> None:
    server = start_redis(tmp_path)
    try:
        asyncio.run(_listener_scenario(server, tmp_path))
    finally:
        server.stop()


async def _listener_scenario(server: RedisHandle, base: Path) -> None:
    tenant, other = uuid.uuid4(), uuid.uuid4()
    completions = Completions(server.url)
    completions.start()
    publisher = redis.Redis.from_url(server.url)
    try:

        def expects(comparison_id: str) -> bool:
            completions.created(comparison_id, tenant)
            return completions.unfinished(comparison_id, tenant)

        # Created once subscribed: unfinished for its tenant, for nobody else.
        await _until(lambda: expects("a"), "the listener never subscribed")
        assert not completions.unfinished("a", other)
        assert not completions.unfinished("never-created", tenant)

        # Announced: finished (the waiting request reads it).
        publisher.publish(FINISHED_CHANNEL, "a")
        await _until(lambda: not completions.unfinished("a", tenant), "never heard of a")

        # Announced before its creation was noted (a quick worker): never expected.
        publisher.publish(FINISHED_CHANNEL, "b")
        assert expects("c")
        publisher.publish(FINISHED_CHANNEL, "c")
        await _until(lambda: not completions.unfinished("c", tenant), "never heard of c")
        assert not expects("b")  # heard before c, in order

        # Redis restarted: what was expected before may have been announced unheard.
        assert expects("d")
        port = int(server.url.rsplit(":", 1)[1].split("/")[0])
        server.stop()
        await _until(lambda: not completions.unfinished("d", tenant), "the drop went unnoticed")
        assert not expects("e")  # not subscribed: nothing is expected
        restarted = start_redis(base, port=port)
        try:
            await _until(lambda: expects("f"), "the listener never subscribed again")
            assert not completions.unfinished("d", tenant)
        finally:
            restarted.stop()
    finally:
        publisher.close()
        await completions.stop()
