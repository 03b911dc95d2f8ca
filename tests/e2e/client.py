"""Small HTTP helpers the end-to-end tests share."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import httpx

PROBLEM = "application/problem+json"


def upload(api: httpx.Client, path: Path, *, data: dict[str, Any] | None = None) -> httpx.Response:
    with open(path, "rb") as file:
        return api.post("/v1/recordings", files={"file": (path.name, file)}, data=data or {})


def wait_for(api: httpx.Client, comparison_id: str, timeout_s: float = 30.0) -> dict[str, Any]:
    """Poll the comparison until it has succeeded or failed."""
    deadline = time.monotonic() + timeout_s
    while True:
        response = api.get(f"/v1/comparisons/{comparison_id}")
        assert response.status_code == 200, response.text
        body: dict[str, Any] = response.json()
        if body["status"] in ("succeeded", "failed"):
            return body
        if time.monotonic() > deadline:
            raise AssertionError(f"comparison {comparison_id} still {body['status']}")
        time.sleep(0.05)


def compare_ids(api: httpx.Client, reference_id: str, candidate_id: str) -> dict[str, Any]:
    response = api.post(
        "/v1/comparisons", json={"reference_id": reference_id, "candidate_id": candidate_id}
    )
    assert response.status_code == 202, response.text
    return wait_for(api, response.json()["id"])


def assert_problem(
    response: httpx.Response, status: int, code: str | None = None
) -> dict[str, Any]:
    """The response is an RFC 9457 problem with this status (and code); its body."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM), response.headers
    body: dict[str, Any] = response.json()
    assert body["status"] == status
    assert {"type", "title", "detail", "code"} <= body.keys()
    assert "Traceback" not in response.text
    if code is not None:
        assert body["code"] == code, body
    return body


def all_recordings(api: httpx.Client) -> list[dict[str, Any]]:
    """Every recording, following the cursor."""
    items: list[dict[str, Any]] = []
    cursor = None
    while True:
        params: dict[str, Any] = {"limit": 500}
        if cursor:
            params["cursor"] = cursor
        page = api.get("/v1/recordings", params=params)
        assert page.status_code == 200, page.text
        body = page.json()
        items += body["items"]
        cursor = body["next_cursor"]
        if cursor is None:
            return items
