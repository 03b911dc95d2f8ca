"""A few C3D reader sandboxes shared by the API's threads.

A ``ReaderSandbox`` parses one file at a time (its lock serialises ``read``),
so one sandbox for the whole API would make every upload wait behind the one
being parsed, and a file that hangs the reader would hold the others for the
whole parse timeout. A small pool lets that many parses run at once; a request
that finds all of them busy waits for the first free one. Each sandbox is a
long-lived child process, started on its first read.
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Iterator
from contextlib import contextmanager

from services.c3d import ReaderSandbox, Recording
from services.c3d.sandbox import FALLBACK_TARGET


class SandboxPool:
    def __init__(self, *, size: int, timeout_s: float) -> None:
        if size < 1:
            raise ValueError("a sandbox pool needs at least one sandbox")
        self._all = [
            ReaderSandbox(timeout_s=timeout_s, on_timeout=FALLBACK_TARGET) for _ in range(size)
        ]
        self._free: queue.SimpleQueue[ReaderSandbox] = queue.SimpleQueue()
        for sandbox in self._all:
            self._free.put(sandbox)
        self._closed = threading.Event()

    @contextmanager
    def lease(self) -> Iterator[ReaderSandbox]:
        """A sandbox for this thread alone until the block ends."""
        if self._closed.is_set():
            raise RuntimeError("the sandbox pool is closed")
        sandbox = self._free.get()
        try:
            yield sandbox
        finally:
            self._free.put(sandbox)

    def read(self, path: str | os.PathLike[str]) -> Recording:
        """Parse ``path`` in the first free sandbox (a ``RecordingReader``)."""
        with self.lease() as sandbox:
            return sandbox.read(path)

    def close(self) -> None:
        self._closed.set()
        for sandbox in self._all:
            sandbox.close()
