"""``/metrics`` on the running service: its series, and how they move when comparisons run.

Every request this test makes goes through a client that notes its method,
route and status, so the request counters' deltas can be checked exactly
(scrapes of ``/metrics`` are not counted by the API, and nothing else talks
to the stack while a test runs).
"""

from __future__ import annotations

import collections
import re
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from api.metrics_collector import KNOWN_FAILURE_REASONS, SOURCES
from broker.queue import INTERACTIVE_QUEUE, QUEUES, RUN_COMPARISON_TASK, make_celery
from services.c3d.write import write_c3d
from services.db.models import COMPARISON_STATUSES
from tests.e2e.client import bearer, compare_ids, upload, wait_for
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(180)

SYDNEY = "c3d-parser/tests/data/Sydney/dynamic"
# The templates of the routes this test calls, as the API labels them.
_ROUTES = (
    (re.compile(r"/v1/recordings"), "/v1/recordings"),
    (re.compile(r"/v1/comparisons"), "/v1/comparisons"),
    (re.compile(r"/v1/comparisons/[^/]+"), "/v1/comparisons/{comparison_id}"),
)

Labels = frozenset[tuple[str, str]]


@dataclass(frozen=True)
class Scrape:
    """One parsed exposition: every sample by name and labels, and the families' types."""

    samples: dict[tuple[str, Labels], float]
    types: dict[str, str]

    def value(self, name: str, **labels: str) -> float:
        """The sample's value; 0 for a series not (yet) exposed, as Prometheus would treat it."""
        return self.samples.get((name, frozenset(labels.items())), 0.0)

    def labelled(self, name: str) -> list[dict[str, str]]:
        return [dict(labels) for sample, labels in self.samples if sample == name]


def scrape(client: httpx.Client) -> Scrape:
    response = client.get("/metrics")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"].startswith("text/plain")
    samples: dict[tuple[str, Labels], float] = {}
    types: dict[str, str] = {}
    for family in text_string_to_metric_families(response.text):
        types[family.name] = family.type
        for sample in family.samples:
            samples[(sample.name, frozenset(sample.labels.items()))] = sample.value
    return Scrape(samples, types)


def _template(path: str) -> str:
    for pattern, template in _ROUTES:
        if pattern.fullmatch(path):
            return template
    raise AssertionError(f"this test does not call {path}")


@pytest.fixture
def counted(
    stack: Stack, api_key: str
) -> Iterator[tuple[httpx.Client, collections.Counter[tuple[str, str, str]]]]:
    """A client of the default tenant, and the (method, route, status) of each request it made."""
    calls: collections.Counter[tuple[str, str, str]] = collections.Counter()

    def note(response: httpx.Response) -> None:
        request = response.request
        calls[(request.method, _template(request.url.path), str(response.status_code))] += 1

    with httpx.Client(
        base_url=stack.url, timeout=60.0, headers=bearer(api_key), event_hooks={"response": [note]}
    ) as client:
        yield client, calls


def _until(predicate: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"not within {timeout_s:g} s: {what}")
        time.sleep(0.05)


def _stranger(path: Path) -> Path:
    """A recording whose markers no Sydney trial has: comparing with it fails."""
    rng = np.random.default_rng(11)
    write_c3d(path, rng.normal(size=(60, 3, 3)) * 100.0, ["ALIEN1", "ALIEN2", "ALIEN3"], 60.0)
    return path


def test_metrics_expose_requests_queues_and_comparisons_and_move_when_jobs_run(
    stack: Stack,
    anonymous_api: httpx.Client,
    counted: tuple[httpx.Client, collections.Counter[tuple[str, str, str]]],
    corpus: Path,
    tmp_path: Path,
) -> None:
    client, calls = counted
    # No API key: the stack sets no C3DSIM_METRICS_TOKEN, so /metrics is open.
    before = scrape(anonymous_api)
    assert before.types["c3dsim_http_requests"] == "counter"
    assert before.types["c3dsim_http_request_duration_seconds"] == "histogram"
    assert before.types["c3dsim_comparison_failures"] == "counter"
    assert before.types["c3dsim_comparison_duration_seconds"] == "histogram"
    assert before.types["c3dsim_comparisons"] == "gauge"
    assert {labels["queue"] for labels in before.labelled("c3dsim_queue_depth")} == set(QUEUES)
    for queue in QUEUES:
        assert before.value("c3dsim_queue_depth", queue=queue) >= 0
    assert {labels["status"] for labels in before.labelled("c3dsim_comparisons")} == set(
        COMPARISON_STATUSES
    )
    for source in SOURCES:
        assert before.value("c3dsim_metrics_source_up", source=source) == 1
    # Known reasons are there before their first failure, so increase() sees it.
    assert {labels["reason"] for labels in before.labelled("c3dsim_comparison_failures_total")} >= (
        KNOWN_FAILURE_REASONS
    )

    sydney = corpus / SYDNEY
    ids = {}
    for name, path in (
        ("gait03", sydney / "S4-AMGait03.c3d"),
        ("gait07", sydney / "S4-AMGait07.c3d"),
        ("stranger", _stranger(tmp_path / "stranger.c3d")),
    ):
        response = upload(client, path)
        assert response.status_code in (200, 201), response.text
        ids[name] = response.json()["id"]
    succeeded = [
        compare_ids(client, ids["gait03"], ids["gait07"]),
        compare_ids(client, ids["gait07"], ids["gait03"]),
    ]
    failed = compare_ids(client, ids["gait03"], ids["stranger"])
    assert [done["status"] for done in succeeded] == ["succeeded", "succeeded"]
    assert failed["status"] == "failed"
    reason = failed["error"]["code"]
    assert reason == "no_common_markers"

    # Messages wait in Redis while no worker consumes the queue.
    control = make_celery(stack.redis_url, visibility_timeout_s=3600, task_time_limit_s=300)
    # Named, so that a broadcast returns once each has answered, not at its timeout.
    workers = [name for reply in control.control.ping(timeout=1.0) for name in reply]
    assert workers
    pause = {"destination": workers, "limit": len(workers), "reply": True, "timeout": 5.0}
    try:
        assert len(control.control.cancel_consumer(INTERACTIVE_QUEUE, **pause)) == len(workers)
        try:
            waiting = scrape(anonymous_api).value("c3dsim_queue_depth", queue=INTERACTIVE_QUEUE)
            queued = client.post(
                "/v1/comparisons",
                json={"reference_id": ids["gait07"], "candidate_id": ids["gait07"]},
            )
            assert queued.status_code == 202, queued.text
            _until(
                lambda: (
                    scrape(anonymous_api).value("c3dsim_queue_depth", queue=INTERACTIVE_QUEUE)
                    == waiting + 1
                ),
                "the queued comparison is counted in the interactive queue",
            )
            # The message is its drain's; the comparison itself waits for that drain.
            assert scrape(anonymous_api).value("c3dsim_interactive_pending") == 1
            # kombu keeps a list per priority step ("interactive\x06\x169" here);
            # the depth is their sum. A task for no comparison is dropped by the worker.
            control.send_task(
                RUN_COMPARISON_TASK, args=[str(uuid.uuid4())], queue=INTERACTIVE_QUEUE, priority=9
            )
            _until(
                lambda: (
                    scrape(anonymous_api).value("c3dsim_queue_depth", queue=INTERACTIVE_QUEUE)
                    == waiting + 2
                ),
                "a message of another priority is counted too",
            )
        finally:
            assert len(control.control.add_consumer(INTERACTIVE_QUEUE, **pause)) == len(workers)
    finally:
        control.close()
    succeeded.append(wait_for(client, queued.json()["id"]))
    assert succeeded[-1]["status"] == "succeeded"
    _until(
        lambda: (
            scrape(anonymous_api).value("c3dsim_queue_depth", queue=INTERACTIVE_QUEUE) == waiting
        ),
        "the worker drains the queue again",
    )
    assert scrape(anonymous_api).value("c3dsim_interactive_pending") == 0

    after = scrape(anonymous_api)
    # Requests: exactly those this test made, per method, route template and status.
    assert calls[("POST", "/v1/comparisons", "202")] == 4
    for (method, route, status), n in calls.items():
        labels = {"method": method, "route": route, "status": status}
        assert (
            after.value("c3dsim_http_requests_total", **labels)
            - before.value("c3dsim_http_requests_total", **labels)
            == n
        ), labels
    per_route: collections.Counter[tuple[str, str]] = collections.Counter()
    for (method, route, _), n in calls.items():
        per_route[(method, route)] += n
    for (method, route), n in per_route.items():
        name = "c3dsim_http_request_duration_seconds_count"
        assert (
            after.value(name, method=method, route=route)
            - before.value(name, method=method, route=route)
            == n
        )
    # Raw paths never become labels, and scrapes are not counted.
    routes = {labels["route"] for labels in after.labelled("c3dsim_http_requests_total")}
    assert not any(ids["gait03"] in route for route in routes)
    assert "/metrics" not in routes

    # Comparisons, read from PostgreSQL.
    def delta(name: str, **labels: str) -> float:
        return after.value(name, **labels) - before.value(name, **labels)

    assert delta("c3dsim_comparisons", status="succeeded") == len(succeeded) == 3
    assert delta("c3dsim_comparisons", status="failed") == 1
    assert delta("c3dsim_comparison_failures_total", reason=reason) == 1
    histogram = "c3dsim_comparison_duration_seconds"
    assert delta(f"{histogram}_count") == len(succeeded)
    assert delta(f"{histogram}_sum") > 0
    bounds = sorted(
        (float(labels["le"]), after.value(f"{histogram}_bucket", **labels))
        for labels in after.labelled(f"{histogram}_bucket")
    )
    counts = [n for _, n in bounds]
    assert counts == sorted(counts), "buckets are cumulative"
    assert bounds[-1] == (float("inf"), after.value(f"{histogram}_count"))
