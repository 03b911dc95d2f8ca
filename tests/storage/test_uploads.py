"""Uploads stream to a temp file while hashing, and stop at the size limit."""

from __future__ import annotations

import asyncio
import hashlib
import os
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from services.storage import UploadTooLarge, receive_upload

CHUNK = 64 * 1024


def _chunks(data: bytes) -> Iterator[bytes]:
    for start in range(0, len(data), CHUNK):
        yield data[start : start + CHUNK]


async def _async_chunks(data: bytes) -> AsyncIterator[bytes]:
    for chunk in _chunks(data):
        await asyncio.sleep(0)
        yield chunk


def test_the_hash_and_size_are_those_of_the_bytes(tmp_path: Path) -> None:
    data = os.urandom(5 * CHUNK + 123)

    upload = asyncio.run(receive_upload(_chunks(data), tmp_dir=tmp_path, limit_bytes=len(data)))

    assert upload.sha256 == hashlib.sha256(data).hexdigest()
    assert upload.size == len(data) and upload.path.read_bytes() == data
    assert upload.path.parent == tmp_path
    upload.discard()
    assert list(tmp_path.iterdir()) == []


def test_an_async_stream_is_received_the_same_way(tmp_path: Path) -> None:
    data = os.urandom(3 * CHUNK)

    upload = asyncio.run(receive_upload(_async_chunks(data), tmp_dir=tmp_path, limit_bytes=2**20))

    assert upload.sha256 == hashlib.sha256(data).hexdigest() and upload.size == len(data)


def test_the_limit_stops_a_stream_without_length_as_soon_as_it_is_passed(tmp_path: Path) -> None:
    sent = 0

    def endless() -> Iterator[bytes]:
        nonlocal sent
        while True:
            sent += 1
            yield b"\0" * CHUNK

    with pytest.raises(UploadTooLarge) as raised:
        asyncio.run(receive_upload(endless(), tmp_dir=tmp_path, limit_bytes=10 * CHUNK + 1))

    assert sent == 11  # the chunk that passed the limit, and not one more
    assert raised.value.limit_bytes == 10 * CHUNK + 1
    assert list(tmp_path.iterdir()) == []


def test_the_limit_applies_to_async_streams_too(tmp_path: Path) -> None:
    with pytest.raises(UploadTooLarge):
        asyncio.run(
            receive_upload(_async_chunks(b"x" * 4 * CHUNK), tmp_dir=tmp_path, limit_bytes=CHUNK)
        )
    assert list(tmp_path.iterdir()) == []


def test_a_stream_that_breaks_leaves_no_temp_file(tmp_path: Path) -> None:
    def broken() -> Iterator[bytes]:
        yield b"start"
        raise ConnectionResetError("client went away")

    with pytest.raises(ConnectionResetError):
        asyncio.run(receive_upload(broken(), tmp_dir=tmp_path, limit_bytes=2**20))
    assert list(tmp_path.iterdir()) == []
