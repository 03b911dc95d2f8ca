"""Helpers shared by the database and storage tests: a sandbox, uploads of real files."""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.c3d import ReaderSandbox
from services.storage import Upload, receive_upload

SAMPLE01 = "kineticstoolkit/data/c3d_test_suite/Sample01"
WALKING = "c3dio/tests/c3d_org_samples/sample_26"  # Qualisys, one subject, 25 markers
SYDNEY = "c3d-parser/tests/data/Sydney/dynamic"  # Vicon Nexus, events and model outputs


@pytest.fixture(scope="session")
def sandbox() -> Iterator[ReaderSandbox]:
    with ReaderSandbox(timeout_s=30) as box:
        yield box


def upload_of(path: Path, tmp_dir: Path, *, limit_bytes: int = 2**30) -> Upload:
    """``path`` received as an upload would be, into a temp file under ``tmp_dir``."""

    def chunks() -> Iterator[bytes]:
        with open(path, "rb") as source:
            while chunk := source.read(64 * 1024):
                yield chunk

    return asyncio.run(receive_upload(chunks(), tmp_dir=tmp_dir, limit_bytes=limit_bytes))
