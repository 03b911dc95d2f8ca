"""Bad uploads are answered with 4xx problems, leave nothing stored, and harm nobody.

Each case checks, after the answer: no new recording, no new blob, no temp
file left, and the API and the worker still up (health, readiness, and a
comparison that still succeeds).
"""

from __future__ import annotations

import random
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from tests.e2e.client import all_recordings, assert_problem, compare_ids, upload
from tests.e2e.conftest import UPLOAD_LIMIT_BYTES
from tests.e2e.stack import Stack

pytestmark = pytest.mark.timeout(120)

C3D_CODES = {
    "not_c3d",
    "truncated",
    "unsupported",
    "unreadable",
    "unknown_units",
    "reader_crashed",
    "reader_timeout",
    "reader_out_of_memory",
}


@pytest.fixture
def nothing_stored(
    api: httpx.Client, stack: Stack, recordings: dict[str, dict[str, Any]]
) -> Iterator[None]:
    """The test leaves the stored recordings and blobs as they were, and the service up."""
    rows = {item["id"] for item in all_recordings(api)}
    blobs = stack.blob_files()
    yield
    assert {item["id"] for item in all_recordings(api)} == rows
    assert stack.blob_files() == blobs
    assert stack.upload_temp_files() == []
    assert stack.alive()
    assert api.get("/healthz").status_code == 200
    assert api.get("/readyz").status_code == 200
    done = compare_ids(api, recordings["reference"]["id"], recordings["candidate"]["id"])
    assert done["status"] == "succeeded"


def _bytes_that_are_not_c3d() -> bytes:
    data = bytearray(random.Random(7).randbytes(4096))
    data[1] = 0x00  # never the C3D key 0x50 by chance
    return bytes(data)


@pytest.mark.usefixtures("nothing_stored")
def test_random_bytes_are_not_c3d(api: httpx.Client, tmp_path: Path) -> None:
    path = tmp_path / "noise.c3d"
    path.write_bytes(_bytes_that_are_not_c3d())
    body = assert_problem(upload(api, path), 422, "not_c3d")
    assert "not a C3D file" in body["detail"]


@pytest.mark.usefixtures("nothing_stored")
def test_a_file_cut_in_half_is_truncated(
    api: httpx.Client, tmp_path: Path, reference_file: Path
) -> None:
    data = reference_file.read_bytes()
    half = tmp_path / "half.c3d"
    half.write_bytes(data[: len(data) // 2])
    body = assert_problem(upload(api, half), 422, "truncated")
    assert "truncated" in body["detail"]


@pytest.mark.usefixtures("nothing_stored")
def test_a_file_that_breaks_ezc3d_is_refused(api: httpx.Client, corpus: Path) -> None:
    # ezc3d hangs or allocates without end on this corrupt parameter section.
    path = corpus / "btkdata/Input/C3DSamples/c3d.org/sample18/bad_parameter_section.c3d"
    body = assert_problem(upload(api, path), 422)
    assert body["code"] in C3D_CODES
    assert body["detail"]


@pytest.mark.usefixtures("nothing_stored")
def test_an_upload_over_the_limit_answers_413_while_streaming(api: httpx.Client) -> None:
    boundary = "c3dsim-test-boundary"

    def body() -> Iterator[bytes]:
        # A generator: httpx sends it chunked, with no Content-Length to go by.
        yield (
            f"--{boundary}\r\n"
            'Content-Disposition: form-data; name="file"; filename="big.c3d"\r\n'
            "Content-Type: application/octet-stream\r\n\r\n"
        ).encode()
        chunk = b"\x02\x50" + bytes(2**20 - 2)
        for _ in range(UPLOAD_LIMIT_BYTES // len(chunk) + 2):
            yield chunk
        yield f"\r\n--{boundary}--\r\n".encode()

    response = api.post(
        "/v1/recordings",
        content=body(),
        headers={"content-type": f"multipart/form-data; boundary={boundary}"},
    )
    assert "content-length" not in response.request.headers
    problem = assert_problem(response, 413, "upload_too_large")
    assert problem["limit_bytes"] == UPLOAD_LIMIT_BYTES


@pytest.mark.usefixtures("nothing_stored")
def test_an_upload_declared_over_the_limit_is_refused_before_its_body(
    stack: Stack, api_key: str
) -> None:
    # What curl does for a large file: send the headers, wait for 100 Continue.
    address = stack.url.removeprefix("http://")
    host, port = address.split(":")
    declared = UPLOAD_LIMIT_BYTES * 2
    head = (
        "POST /v1/recordings HTTP/1.1\r\n"
        f"Host: {address}\r\n"
        f"Authorization: Bearer {api_key}\r\n"
        "Content-Type: multipart/form-data; boundary=b\r\n"
        f"Content-Length: {declared}\r\n"
        "Expect: 100-continue\r\n\r\n"
    )
    with socket.create_connection((host, int(port)), timeout=10) as connection:
        connection.sendall(head.encode())
        reply = b""
        while b"\r\n\r\n" not in reply:
            chunk = connection.recv(65536)
            if not chunk:
                break
            reply += chunk
    status_line, _, rest = reply.partition(b"\r\n")
    assert status_line.startswith(b"HTTP/1.1 413"), reply[:200]  # no 100 Continue first
    assert b"application/problem+json" in rest.lower()


@pytest.mark.usefixtures("nothing_stored")
def test_a_bad_file_in_a_multipart_comparison_stores_no_comparison(
    api: httpx.Client, tmp_path: Path, reference_file: Path
) -> None:
    before = api.get("/v1/comparisons", params={"limit": 500}).json()["items"]
    noise = tmp_path / "noise.c3d"
    noise.write_bytes(_bytes_that_are_not_c3d())
    with open(reference_file, "rb") as ref, open(noise, "rb") as bad:
        response = api.post(
            "/v1/comparisons",
            files={"reference": (reference_file.name, ref), "candidate": (noise.name, bad)},
        )
    assert_problem(response, 422, "not_c3d")
    assert api.get("/v1/comparisons", params={"limit": 500}).json()["items"] == before


@pytest.mark.usefixtures("nothing_stored")
def test_a_multipart_body_cut_before_its_end_is_malformed(api: httpx.Client) -> None:
    boundary = "cut"
    content = (
        f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="x.c3d"\r\n\r\n'
    ).encode() + b"\x02\x50" * 100
    response = api.post(
        "/v1/recordings",
        content=content,
        headers={"content-type": f"multipart/form-data; boundary={boundary}"},
    )
    assert_problem(response, 400, "malformed_body")
