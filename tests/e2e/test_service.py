"""Health, readiness, request ids and logs of the running service."""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.e2e.client import assert_problem, compare_ids
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(60)


def test_healthz_and_readyz_answer_200(api: httpx.Client) -> None:
    assert api.get("/healthz").json() == {"status": "ok"}
    ready = api.get("/readyz")
    assert ready.status_code == 200
    assert ready.json()["checks"] == {"postgres": "ok", "redis": "ok"}


def test_request_id_is_echoed_and_carried_by_the_log(api: httpx.Client, stack: Stack) -> None:
    response = api.get("/v1/recordings", params={"limit": 1}, headers={"X-Request-ID": "trace-42"})
    assert response.headers["x-request-id"] == "trace-42"
    generated = api.get("/healthz").headers["x-request-id"]
    assert len(generated) == 32
    problem = assert_problem(api.get("/v1/nowhere", headers={"X-Request-ID": "trace-43"}), 404)
    assert problem["request_id"] == "trace-43"
    # The request's line is written once the answer is sent: it may lag a little.
    lines = stack.wait_for_log("api", lambda r: r.get("request_id") == "trace-42")
    assert lines and lines[-1]["path"] == "/v1/recordings" and lines[-1]["status"] == 200
    assert {"ts", "level", "logger", "msg"} <= lines[-1].keys()


def test_worker_log_lines_carry_the_comparison_id(
    api: httpx.Client, stack: Stack, recordings: dict[str, dict[str, Any]]
) -> None:
    done = compare_ids(api, recordings["reference"]["id"], recordings["candidate"]["id"])
    finished = stack.wait_for_log(
        "worker",
        lambda r: r.get("comparison_id") == done["id"] and r.get("msg") == "comparison finished",
    )
    assert finished and finished[0]["status"] == "succeeded"
    assert finished[0]["logger"] == "c3dsim.worker.comparisons"


def test_openapi_describes_the_endpoints(api: httpx.Client) -> None:
    schema = api.get("/openapi.json").json()
    assert {"/v1/recordings", "/v1/recordings/{recording_id}", "/v1/recordings/{recording_id}/file",
            "/v1/comparisons", "/v1/comparisons/{comparison_id}", "/healthz", "/readyz"} <= set(
        schema["paths"]
    )  # fmt: skip
    assert api.get("/docs").status_code == 200
