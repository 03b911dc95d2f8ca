"""``/metrics`` in process: the token, answering with Redis and PostgreSQL gone, request ids.

The app is the real one, its database and Redis URLs pointing where nothing
listens: the lifespan starts (it connects lazily) and every store read fails
at once with "connection refused". The e2e test shows the series moving on a
real stack.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from prometheus_client import CollectorRegistry, generate_latest
from prometheus_client.core import Metric
from prometheus_client.parser import text_string_to_metric_families
from prometheus_client.registry import Collector
from pydantic import SecretStr
from sqlalchemy import Engine, text
from sqlalchemy.exc import OperationalError

from api.app import create_app
from api.metrics_collector import (
    KNOWN_FAILURE_REASONS,
    SOURCES,
    ComparisonCounts,
    DurationHistogram,
    bounded_connection,
    comparison_families,
    duration_family,
    queue_keys,
    read_comparison_counts,
)
from devstack.servers import PostgresHandle
from services.db.models import COMPARISON_STATUSES
from services.db.session import make_engine
from services.logs import ContextFilter, JsonFormatter
from services.settings import Settings

pytestmark = pytest.mark.timeout(60)

TOKEN = "scrape-secret-42"
_NOWHERE_DB = "postgresql://c3dsim@127.0.0.1:1/c3dsim"
_NOWHERE_REDIS = "redis://127.0.0.1:1/0"


def _client(tmp_path: Path, metrics_token: str | None = None) -> TestClient:
    settings = Settings(
        database_url=_NOWHERE_DB,
        redis_url=_NOWHERE_REDIS,
        data_dir=tmp_path,
        metrics_token=None if metrics_token is None else SecretStr(metrics_token),
    )
    app = create_app(settings)
    return TestClient(app, raise_server_exceptions=False)


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with _client(tmp_path) as client:
        yield client


class _Fixed(Collector):
    def __init__(self, families: list[Metric]) -> None:
        self.families = families

    def collect(self) -> Iterator[Metric]:
        return iter(self.families)


def _samples(text: str) -> dict[tuple[str, frozenset[tuple[str, str]]], float]:
    return {
        (sample.name, frozenset(sample.labels.items())): sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
    }


def test_metrics_answer_with_the_request_series_when_redis_and_postgres_are_down(
    client: TestClient,
) -> None:
    for _ in range(2):
        assert client.get("/healthz").status_code == 200
    assert client.get("/no/such/path").status_code == 404
    response = client.get("/metrics")
    assert response.status_code == 200
    samples = _samples(response.text)

    def requests(**labels: str) -> float:
        return samples.get(("c3dsim_http_requests_total", frozenset(labels.items())), 0.0)

    assert requests(method="GET", route="/healthz", status="200") == 2
    assert requests(method="GET", route="unmatched", status="404") == 1
    assert not any(
        dict(labels).get("route") == "/metrics" for name, labels in samples if "http" in name
    )
    for source in SOURCES:
        assert samples[("c3dsim_metrics_source_up", frozenset({("source", source)}))] == 0
    names = {name for name, _ in samples}
    assert not names & {"c3dsim_queue_depth", "c3dsim_comparisons"}


def test_metrics_ask_for_the_token_when_one_is_configured(tmp_path: Path) -> None:
    with _client(tmp_path, metrics_token=TOKEN) as client:
        missing = client.get("/metrics")
        assert missing.status_code == 401
        assert missing.headers["content-type"].startswith("application/problem+json")
        assert missing.json()["code"] == "missing_metrics_token"
        assert missing.headers["www-authenticate"].startswith("Bearer")
        wrong = client.get("/metrics", headers={"Authorization": "Bearer not-the-token"})
        assert wrong.status_code == 401 and wrong.json()["code"] == "invalid_metrics_token"
        right = client.get("/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
        assert right.status_code == 200
        assert "c3dsim_http_requests" in {
            family.name for family in text_string_to_metric_families(right.text)
        }


def test_log_lines_during_a_request_carry_its_id_also_from_a_worker_thread(
    client: TestClient, caplog: pytest.LogCaptureFixture
) -> None:
    context = ContextFilter()
    caplog.handler.addFilter(context)
    try:
        # DEBUG: a scrape that succeeded is a quiet line.
        with caplog.at_level(logging.DEBUG):
            response = client.get("/metrics", headers={"X-Request-ID": "scrape-7"})
    finally:
        caplog.handler.removeFilter(context)
    assert response.headers["x-request-id"] == "scrape-7"
    # The store warnings are logged by the collector in the endpoint's thread
    # pool, the request's own line by the middleware on the event loop.
    warnings = [r for r in caplog.records if r.getMessage().startswith("metrics: ")]
    assert {r.__dict__["source"] for r in warnings} == set(SOURCES)
    request_lines = [r for r in caplog.records if r.name == "c3dsim.api.request"]
    assert request_lines and warnings
    for record in [*warnings, *request_lines]:
        assert json.loads(JsonFormatter().format(record))["request_id"] == "scrape-7"


def test_a_malformed_request_id_is_replaced_by_a_generated_one(client: TestClient) -> None:
    response = client.get("/healthz", headers={"X-Request-ID": "two words\twith a tab"})
    generated = response.headers["x-request-id"]
    assert len(generated) == 32 and int(generated, 16) >= 0


def test_queue_depth_reads_the_lists_kombu_keeps_per_priority() -> None:
    # kombu's Redis transport: the queue's own name for priority 0, then
    # name + "\x06\x16" + step for each other step of [0, 3, 6, 9].
    assert queue_keys("interactive") == [
        "interactive",
        "interactive\x06\x163",
        "interactive\x06\x166",
        "interactive\x06\x169",
    ]


def test_the_duration_histogram_is_cumulative_and_ends_with_the_count() -> None:
    counts = ComparisonCounts(
        by_status={"queued": 0, "running": 1, "succeeded": 3, "failed": 1},
        failures_by_reason={"no_common_markers": 1},
    )
    histogram = DurationHistogram(buckets_s=(0.01, 0.1), cumulative=(1, 2), count=3, sum_s=0.5)
    registry = CollectorRegistry()
    registry.register(_Fixed([*comparison_families(counts), duration_family(histogram)]))
    samples = _samples(generate_latest(registry).decode())
    bucket = "c3dsim_comparison_duration_seconds_bucket"
    assert samples[(bucket, frozenset({("le", "0.01")}))] == 1
    assert samples[(bucket, frozenset({("le", "0.1")}))] == 2
    assert samples[(bucket, frozenset({("le", "+Inf")}))] == 3
    assert samples[("c3dsim_comparison_duration_seconds_count", frozenset())] == 3
    assert samples[("c3dsim_comparison_duration_seconds_sum", frozenset())] == 0.5
    reason = frozenset({("reason", "no_common_markers")})
    assert samples[("c3dsim_comparison_failures_total", reason)] == 1


@pytest.fixture
def one_connection(engine: Engine, postgres: PostgresHandle) -> Iterator[Engine]:
    """The run's database (``engine`` migrated it) through a pool of one connection."""
    single = make_engine(postgres.url, pool_size=1, max_overflow=0)
    yield single
    single.dispose()


def test_a_slow_statement_is_cut_off_and_the_timeout_leaves_with_the_transaction(
    one_connection: Engine,
) -> None:
    with (
        pytest.raises(OperationalError, match="statement timeout"),
        bounded_connection(one_connection, 50) as connection,
    ):
        connection.execute(text("SELECT pg_sleep(5)"))
    # The pooled connection serves requests next: no timeout of the scrape's on it.
    counts = read_comparison_counts(one_connection, statement_timeout_ms=50)
    with one_connection.connect() as connection:
        assert connection.execute(text("SHOW statement_timeout")).scalar() == "0"
    assert set(counts.by_status) == set(COMPARISON_STATUSES)
    assert set(counts.failures_by_reason) >= KNOWN_FAILURE_REASONS
