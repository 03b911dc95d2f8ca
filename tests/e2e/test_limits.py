"""Limits before work: the key and the declared size are judged before any of the body is read.

Raw sockets where it matters: a request that declares a 20 MB body and sends
none of it still gets its answer, which shows the API did not wait for (nor
read) the body. Against the real uvicorn of the e2e stack.
"""

from __future__ import annotations

import json
import socket
import statistics
import threading
import time
from collections.abc import Iterator
from typing import Any
from urllib.parse import urlsplit

import httpx
import pytest

from api.limits import JSON_LIMIT_BYTES
from tests.e2e.client import assert_problem, bearer
from tests.e2e.conftest import UPLOAD_LIMIT_BYTES
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(120)

TWENTY_MB = 20 * 2**20
BODY_ROUTES = ("/v1/erasures", "/v1/batches", "/v1/webhooks", "/v1/comparisons", "/v1/recordings")


def head_only(
    stack: Stack, path: str, headers: dict[str, str], declared: int, timeout_s: float = 10.0
) -> tuple[int, dict[str, Any]]:
    """Send the request line and headers declaring ``declared`` bytes, and no body; the answer."""
    address = urlsplit(stack.url)
    lines = [
        f"POST {path} HTTP/1.1",
        f"Host: {address.hostname}",
        "Content-Type: application/json",
        f"Content-Length: {declared}",
        *(f"{name}: {value}" for name, value in headers.items()),
    ]
    assert address.hostname is not None and address.port is not None
    with socket.create_connection(
        (address.hostname, address.port), timeout=timeout_s
    ) as connection:
        connection.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        received = b""
        while b"\r\n\r\n" not in received:
            chunk = connection.recv(65536)
            assert chunk, "the API closed the connection without answering"
            received += chunk
        head, _, rest = received.partition(b"\r\n\r\n")
        status = int(head.split()[1])
        length = int(
            next(
                line.split(b":", 1)[1]
                for line in head.split(b"\r\n")
                if line.lower().startswith(b"content-length:")
            )
        )
        while len(rest) < length:
            rest += connection.recv(65536)
    return status, json.loads(rest[:length])


@pytest.mark.parametrize("path", BODY_ROUTES)
def test_a_request_without_a_key_is_refused_before_its_body_is_sent(
    stack: Stack, path: str
) -> None:
    # Nothing of the 20 MB is ever sent: the 401 comes from the headers alone.
    status, body = head_only(stack, path, {}, TWENTY_MB)
    assert status == 401 and body["code"] == "missing_api_key", body


@pytest.mark.parametrize("path", BODY_ROUTES)
def test_a_valid_key_with_an_oversized_declared_body_gets_413_at_once(
    stack: Stack, api_key: str, path: str
) -> None:
    declared = 3 * UPLOAD_LIMIT_BYTES + 2 * 2**20  # over every route's limit
    status, body = head_only(stack, path, bearer(api_key), declared)
    assert status == 413 and body["code"] == "body_too_large", body
    assert body["limit_bytes"] < declared


def test_a_declared_size_within_the_limit_is_waited_for(stack: Stack, api_key: str) -> None:
    # The other side of the gate: a small declared body is read, not refused.
    with pytest.raises(TimeoutError):
        head_only(stack, "/v1/erasures", bearer(api_key), 100, timeout_s=1.0)


@pytest.fixture
def health_latencies(stack: Stack) -> Iterator[list[float]]:
    """/healthz timed every 20 ms while the test runs."""
    latencies: list[float] = []
    stop = threading.Event()

    def probe() -> None:
        with httpx.Client(base_url=stack.url, timeout=10) as client:
            while not stop.is_set():
                began = time.perf_counter()
                assert client.get("/healthz").status_code == 200
                latencies.append(time.perf_counter() - began)
                time.sleep(0.02)

    thread = threading.Thread(target=probe, daemon=True)
    thread.start()
    yield latencies
    stop.set()
    thread.join(10)


def test_20_mb_without_a_key_is_answered_401_fast_and_health_is_unaffected(
    stack: Stack, health_latencies: list[float]
) -> None:
    body = b'{"subject": "' + b"x" * TWENTY_MB + b'"}'
    took = []
    with httpx.Client(base_url=stack.url, timeout=30) as client:
        for path in ("/v1/erasures", "/v1/batches", "/v1/webhooks"):
            began = time.perf_counter()
            response = client.post(path, content=body, headers={"Content-Type": "application/json"})
            took.append(time.perf_counter() - began)
            assert_problem(response, 401, "missing_api_key")
    time.sleep(0.1)
    print(
        f"20 MB without a key: 401 in {max(took):.3f} s at most; /healthz meanwhile: "
        f"median {statistics.median(health_latencies) * 1000:.1f} ms, "
        f"max {max(health_latencies) * 1000:.1f} ms over {len(health_latencies)} probes"
    )
    # Liveness bounds only (the issue measured 2.1 s and 2.3 s before the gate).
    assert max(took) < 2.0
    assert health_latencies and max(health_latencies) < 1.0


def test_a_chunked_body_is_stopped_at_the_limit(api: httpx.Client) -> None:
    def chunks() -> Iterator[bytes]:
        yield b'{"subject": "'
        for _ in range(JSON_LIMIT_BYTES // 4096 + 4):
            yield b"x" * 4096
        yield b'"}'

    response = api.post(
        "/v1/erasures", content=chunks(), headers={"Content-Type": "application/json"}
    )
    body = assert_problem(response, 413, "body_too_large")
    assert body["limit_bytes"] == JSON_LIMIT_BYTES


@pytest.mark.parametrize(
    ("authorization", "said"),
    [("c3d_" + "A" * 43, "a key without a scheme"), ("Basic dXNlcjpwYXNz", "'Basic'")],
)
def test_a_key_without_the_bearer_scheme_is_told_so(
    anonymous_api: httpx.Client, authorization: str, said: str
) -> None:
    response = anonymous_api.get("/v1/recordings", headers={"Authorization": authorization})
    body = assert_problem(response, 401, "bearer_scheme_missing")
    assert said in body["detail"] and "Bearer " in body["detail"]
    assert response.headers["www-authenticate"].startswith("Bearer")
