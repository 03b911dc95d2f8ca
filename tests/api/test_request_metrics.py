"""The request's count and duration, taken with its id and log line by one middleware.

Each request made here is counted by hand and set against the series the
app's registry holds: the status the client got (the 500 made of an
unhandled exception too), the route's template (never the raw path), and
scrapes of ``/metrics`` left out.
"""

from __future__ import annotations

import collections
import logging

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from prometheus_client import generate_latest
from prometheus_client.parser import text_string_to_metric_families

from api import problems
from api.metrics import HttpMetrics
from api.middleware import RequestContextMiddleware


def _app(metrics: HttpMetrics) -> FastAPI:
    app = FastAPI()

    @app.get("/items/{n}")
    def item(n: int) -> dict[str, int]:
        return {"n": n}

    @app.get("/boom")
    def boom() -> None:
        raise RuntimeError("unexpected")

    @app.get("/metrics")
    def scrape() -> dict[str, str]:
        return {}

    problems.install(app)
    app.add_middleware(RequestContextMiddleware, metrics=metrics)
    return app


def _series(
    metrics: HttpMetrics,
) -> tuple[dict[tuple[str, str, str], float], dict[tuple[str, str], float]]:
    counts: dict[tuple[str, str, str], float] = {}
    durations: dict[tuple[str, str], float] = {}
    for family in text_string_to_metric_families(generate_latest(metrics.registry).decode()):
        for sample in family.samples:
            if sample.name == "c3dsim_http_requests_total":
                labels = sample.labels
                counts[(labels["method"], labels["route"], labels["status"])] = sample.value
            elif sample.name == "c3dsim_http_request_duration_seconds_count":
                durations[(sample.labels["method"], sample.labels["route"])] = sample.value
    return counts, durations


def test_requests_are_counted_by_template_and_status_the_client_got(
    caplog: pytest.LogCaptureFixture,
) -> None:
    metrics = HttpMetrics()
    client = TestClient(_app(metrics), raise_server_exceptions=False)
    made: collections.Counter[tuple[str, str, str]] = collections.Counter()
    with caplog.at_level(logging.INFO, logger="c3dsim.api.request"):
        for n in (1, 2, 3):
            assert client.get(f"/items/{n}").status_code == 200
            made[("GET", "/items/{n}", "200")] += 1
        assert client.get("/items/x").status_code == 422
        made[("GET", "/items/{n}", "422")] += 1
        assert client.post("/items/1").status_code == 405
        made[("POST", "/items/{n}", "405")] += 1
        assert client.get("/nowhere").status_code == 404
        made[("GET", "unmatched", "404")] += 1
        boom = client.get("/boom")
        assert boom.status_code == 500 and "x-request-id" in boom.headers
        made[("GET", "/boom", "500")] += 1
        assert client.get("/metrics").status_code == 200  # not counted
    counts, durations = _series(metrics)
    assert counts == {key: float(n) for key, n in made.items()}
    per_route: collections.Counter[tuple[str, str]] = collections.Counter()
    for (method, route, _), n in made.items():
        per_route[(method, route)] += n
    assert durations == {route: float(n) for route, n in per_route.items()}
    # Still one line per request, each with its status (a scrape's is DEBUG).
    lines = [r for r in caplog.records if r.name == "c3dsim.api.request"]
    assert [getattr(r, "status", None) for r in lines] == [200, 200, 200, 422, 405, 404, 500]
