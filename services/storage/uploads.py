"""Receiving an upload: stream it to a temp file while hashing, within a size limit."""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from collections.abc import AsyncIterable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO


class UploadTooLarge(Exception):
    """The upload passed the size limit (checked while it streams, not from a header)."""

    code = "upload_too_large"

    def __init__(self, limit_bytes: int) -> None:
        self.limit_bytes = limit_bytes
        self.message = f"the upload is larger than the limit of {limit_bytes} bytes"
        super().__init__(self.message)


@dataclass(frozen=True, slots=True)
class Upload:
    """A received upload, in a temp file the caller owns (and removes with ``discard``)."""

    path: Path
    sha256: str  # hex
    size: int  # bytes

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)


async def receive_upload(
    stream: AsyncIterable[bytes] | Iterable[bytes], *, tmp_dir: Path, limit_bytes: int
) -> Upload:
    """Write ``stream`` to a new file in ``tmp_dir``, hashing it with SHA-256.

    Raises ``UploadTooLarge`` as soon as more than ``limit_bytes`` have arrived.
    On any error (or cancellation) the temp file is removed.
    """
    tmp_dir.mkdir(parents=True, exist_ok=True)
    fd, name = tempfile.mkstemp(dir=tmp_dir, prefix="upload-", suffix=".c3d")
    path = Path(name)
    try:
        with os.fdopen(fd, "wb") as out:
            spool = _Spool(out, limit_bytes)
            if isinstance(stream, AsyncIterable):
                async for chunk in stream:
                    spool.write(chunk)
            else:
                for chunk in stream:
                    spool.write(chunk)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        raise
    return Upload(path=path, sha256=spool.digest.hexdigest(), size=spool.size)


class _Spool:
    def __init__(self, out: BinaryIO, limit_bytes: int) -> None:
        self.out = out
        self.limit_bytes = limit_bytes
        self.digest = hashlib.sha256()
        self.size = 0

    def write(self, chunk: bytes) -> None:
        self.size += len(chunk)
        # Checked before writing: nothing past the limit reaches the disk.
        if self.size > self.limit_bytes:
            raise UploadTooLarge(self.limit_bytes)
        self.digest.update(chunk)
        self.out.write(chunk)
