"""The sandbox's wire: pickled replies whose large buffers travel in shared memory.

A reply is ``(kind, value)``. Buffers of 256 KB or more (a recording's position
array) go through anonymous shared memory (memfd) passed over the Unix socket,
which for 4.5 MB costs ~2 ms instead of ~12 ms through the pipe. The parent
unpickles only what a reader may legitimately send back.
"""

from __future__ import annotations

import io
import mmap
import os
import pickle
import socket
from multiprocessing.connection import Connection
from typing import Any, Final

from .errors import C3DError

_SHARED_MIN_BYTES: Final = 256 * 1024  # smaller buffers are cheaper inside the pickle
_MAX_SHARED_BUFFERS: Final = 64  # a Recording has one large array


_NUMPY_GLOBALS: Final = frozenset(
    {
        (module, name)
        for module in ("numpy.core.multiarray", "numpy._core.multiarray")
        for name in ("_reconstruct", "scalar")
    }
    | {(module, "_frombuffer") for module in ("numpy.core.numeric", "numpy._core.numeric")}
    | {("numpy", "ndarray"), ("numpy", "dtype")}
)
_RECORDING_TYPES: Final = frozenset({"Recording", "Event", "SetAsidePoint", "FileInfo"})


class _ReplyUnpickler(pickle.Unpickler):
    """Unpickles only what a reader may legitimately send back.

    The child runs native code on hostile bytes. Should a file ever take it
    over, a free-form pickle would hand that control to the parent as well.
    """

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _NUMPY_GLOBALS or (
            module == "services.c3d.recording" and name in _RECORDING_TYPES
        ):
            return super().find_class(module, name)
        if module.startswith("services."):
            cls = super().find_class(module, name)
            if isinstance(cls, type) and issubclass(cls, C3DError):
                return cls
        raise pickle.UnpicklingError(f"forbidden object {module}.{name}")


def _memfd_with(data: memoryview) -> int:
    fd = os.memfd_create("c3d-reader-array", os.MFD_CLOEXEC)
    try:
        while data:
            data = data[os.write(fd, data) :]
    except BaseException:
        os.close(fd)
        raise
    return fd


def _dumps(reply: tuple[str, object]) -> tuple[bytes, list[int]]:
    """The pickled reply, and one memfd per large buffer it refers to."""
    large: list[pickle.PickleBuffer] = []

    def keep_in_band(buffer: pickle.PickleBuffer) -> bool:
        if hasattr(os, "memfd_create") and buffer.raw().nbytes >= _SHARED_MIN_BYTES:
            large.append(buffer)
            return False
        return True

    head = pickle.dumps(reply, protocol=5, buffer_callback=keep_in_band)
    fds: list[int] = []
    try:
        for buffer in large:
            fds.append(_memfd_with(buffer.raw()))
    except BaseException:
        for fd in fds:
            os.close(fd)
        raise
    return head, fds


def send_reply(conn: Connection, sock: socket.socket, reply: tuple[str, object]) -> None:
    try:
        head, fds = _dumps(reply)
    except MemoryError:
        head, fds = pickle.dumps(("oom", None)), []
    except Exception as exc:
        failure = (type(exc).__name__, f"its result could not be sent back: {exc}", "")
        head, fds = pickle.dumps(("fail", failure)), []
    try:
        conn.send_bytes(len(fds).to_bytes(4, "little") + head)
        if fds:
            socket.send_fds(sock, [b"F"], fds)
    finally:
        for fd in fds:
            os.close(fd)


def receive_reply(conn: Connection, sock: socket.socket) -> tuple[str, object]:
    """Raises EOFError or OSError if the child died while replying."""
    payload = conn.recv_bytes()
    expected = int.from_bytes(payload[:4], "little")
    if expected > _MAX_SHARED_BUFFERS:
        raise pickle.UnpicklingError(f"{expected} shared buffers")
    buffers: list[mmap.mmap] = []
    if expected:
        marker, fds, _, _ = socket.recv_fds(sock, 1, expected)
        try:
            if marker != b"F" or len(fds) != expected:
                raise EOFError("the reply's shared memory did not arrive")
            # Private, writable mappings: the arrays behave like ordinary ones
            # and live exactly as long as something refers to them.
            buffers = [mmap.mmap(fd, 0, flags=mmap.MAP_PRIVATE) for fd in fds]
        finally:
            for fd in fds:
                os.close(fd)
    reply = _ReplyUnpickler(io.BytesIO(payload[4:]), buffers=buffers).load()
    if not (isinstance(reply, tuple) and len(reply) == 2 and isinstance(reply[0], str)):
        raise pickle.UnpicklingError("not a reply")
    return reply
