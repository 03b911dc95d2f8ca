"""Unknown keys are limited per client address, answered from memory past the limit."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import event

from tests.e2e.client import bearer, make_key
from tests.inprocess import app_on_real_servers

pytestmark = pytest.mark.timeout(120)

LIMIT = 3


@pytest.fixture(scope="module")
def gated(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TestClient, str]]:
    with app_on_real_servers(
        tmp_path_factory.mktemp("unknown-keys"), unknown_key_limit_per_minute=LIMIT
    ) as app:
        yield app


def test_unknown_keys_past_the_limit_get_429_without_a_database_lookup(
    gated: tuple[TestClient, str],
) -> None:
    client, database_url = gated
    engine = client.app.state.services.engine  # type: ignore[attr-defined]
    statements: list[str] = []

    def count(*args: Any) -> None:
        statements.append(str(args[2]))

    event.listen(engine, "before_cursor_execute", count)
    try:
        guesses = [
            client.get("/v1/recordings", headers=bearer(f"c3d_{n:043d}")) for n in range(LIMIT + 3)
        ]
        lookups = [s for s in statements if "api_keys" in s]
    finally:
        event.remove(engine, "before_cursor_execute", count)
    codes = [answer.status_code for answer in guesses]
    # A minute may turn over once during the run: at most one more 401.
    assert codes[:LIMIT] == [401] * LIMIT and codes.count(429) >= 2, codes
    refused = guesses[-1]
    assert refused.json()["code"] == "too_many_invalid_keys"
    assert 1 <= int(refused.headers["retry-after"]) <= 60
    # Only the guesses within the limit cost a lookup.
    assert len(lookups) == codes.count(401), (codes, len(lookups))
    # Another address is not affected, nor is health (it needs no key).
    elsewhere = TestClient(client.app, client=("192.0.2.7", 50000))
    fresh = bearer(make_key(database_url))
    assert elsewhere.get("/v1/recordings", headers=fresh).status_code == 200
    assert client.get("/healthz").status_code == 200
