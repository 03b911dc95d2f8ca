"""Per-key rate limit: a fixed window per minute in a real Redis; 429 with Retry-After."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient

from tests.e2e.client import bearer, make_key
from tests.inprocess import app_on_real_servers

pytestmark = pytest.mark.timeout(120)

LIMIT = 5


@pytest.fixture(scope="module")
def limited(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TestClient, str]]:
    with app_on_real_servers(
        tmp_path_factory.mktemp("rate-limit"), rate_limit_per_minute=LIMIT
    ) as app:
        yield app


def test_a_key_past_its_limit_answers_429_with_retry_after_and_others_are_not_affected(
    limited: tuple[TestClient, str],
) -> None:
    client, database_url = limited
    busy, quiet = make_key(database_url), make_key(database_url)
    answers = [client.get("/v1/recordings", headers=bearer(busy)) for _ in range(LIMIT + 2)]
    codes = [answer.status_code for answer in answers]
    # The window may turn over once during the run; at most one reset.
    assert codes.count(429) >= 1 and codes[:LIMIT].count(200) >= LIMIT - 1, codes
    refused = next(answer for answer in answers if answer.status_code == 429)
    assert refused.headers["content-type"] == "application/problem+json"
    assert refused.json()["code"] == "rate_limited"
    assert 1 <= int(refused.headers["retry-after"]) <= 60
    assert client.get("/v1/recordings", headers=bearer(quiet)).status_code == 200
    # Health checks are not counted, nor limited.
    assert all(client.get("/healthz").status_code == 200 for _ in range(LIMIT + 2))
