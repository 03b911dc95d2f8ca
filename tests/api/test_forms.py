"""The streaming multipart reader, fed the body in pieces as a network would."""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from starlette.requests import Request

from api.comparisons import requested_wait_s
from api.forms import FieldTooLarge, MalformedForm, NotMultipart, StreamingForm

BOUNDARY = "----c3dsim"


def _body(parts: list[tuple[str, str | None, bytes]]) -> bytes:
    out = b""
    for name, filename, data in parts:
        disposition = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out += f"--{BOUNDARY}\r\nContent-Disposition: {disposition}\r\n\r\n".encode()
        out += data + b"\r\n"
    return out + f"--{BOUNDARY}--\r\n".encode()


def _request(body: bytes, piece: int, content_type: str | None = None) -> Request:
    chunks = [body[i : i + piece] for i in range(0, len(body), piece)]

    async def receive() -> dict[str, Any]:
        chunk = chunks.pop(0) if chunks else b""
        return {"type": "http.request", "body": chunk, "more_body": bool(chunks)}

    content_type = content_type or f"multipart/form-data; boundary={BOUNDARY}"
    scope = {
        "type": "http",
        "method": "POST",
        "path": "/",
        "headers": [(b"content-type", content_type.encode())],
    }
    return Request(scope, receive)


async def _read(request: Request) -> list[tuple[str, str | None, bytes]]:
    parts = []
    async for part in StreamingForm(request).parts():
        data = b"".join([chunk async for chunk in part.chunks()])
        parts.append((part.name, part.filename, data))
    return parts


@pytest.mark.parametrize("piece", [1, 7, 64, 65536])
def test_parts_arrive_whole_whatever_the_chunking(piece: int) -> None:
    payload = bytes(range(256)) * 40 + b"\r\n--not-the-boundary\r\n"
    parts = [("subject", None, b"athlete-7"), ("file", "a.c3d", payload), ("tags", None, b"x")]
    assert asyncio.run(_read(_request(_body(parts), piece))) == parts


def test_a_part_left_unread_is_skipped() -> None:
    parts = [("file", "a.c3d", b"\x02\x50" * 1000), ("trial", None, b"3")]

    async def names() -> list[tuple[str, str]]:
        seen = []
        async for part in StreamingForm(_request(_body(parts), 100)).parts():
            if part.name == "trial":
                seen.append((part.name, await part.read_text()))
        return seen

    assert asyncio.run(names()) == [("trial", "3")]


def test_a_body_without_its_closing_boundary_is_malformed() -> None:
    body = _body([("file", "a.c3d", b"abc")])
    with pytest.raises(MalformedForm):
        asyncio.run(_read(_request(body[:-20], 5)))


def test_a_text_field_has_a_size_limit() -> None:
    request = _request(_body([("subject", None, b"x" * 70000)]), 4096)

    async def read_long() -> None:
        async for part in StreamingForm(request).parts():
            await part.read_text()

    with pytest.raises(FieldTooLarge):
        asyncio.run(read_long())


def test_a_body_that_is_not_multipart_is_refused() -> None:
    with pytest.raises(NotMultipart):
        StreamingForm(_request(b"{}", 10, content_type="application/json"))


@pytest.mark.parametrize(
    ("prefer", "seconds"),
    [(None, 0.0), ("wait=5", 5.0), ("respond-async, wait=2.5", 2.5), ("WAIT=100", 30.0),
     ("wait=soon", 0.0), ("handling=lenient", 0.0)],
)  # fmt: skip
def test_the_wait_preference_is_read_and_bounded(prefer: str | None, seconds: float) -> None:
    assert requested_wait_s(prefer) == seconds
