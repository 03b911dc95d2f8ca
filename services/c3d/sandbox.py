"""Parse untrusted C3D files in a child process with time and memory limits.

ezc3d is native code: some corrupt files make it segfault, others make it
allocate without end or loop forever. A crash or a hang must cost one request,
not the process serving it, so parsing runs in a long-lived child and every
way it can fail comes back as one of the typed errors of
:mod:`services.c3d.errors`, within a bounded time.

The child is forked from multiprocessing's fork server, which has numpy,
ezc3d and the reader imported already: a fresh child costs a fork, not a
Python start-up. The parent itself is never forked (it may be a threaded web
or queue worker, where fork() is unsafe), and the fork server is started with
none of the parent's file descriptors, so the child inherits no sockets.

The child's side is in ``sandbox_child.py``; how replies travel back (large
arrays through shared memory) in ``sandbox_wire.py``.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import logging
import os
import signal
import socket
import threading
from dataclasses import dataclass
from multiprocessing import get_context
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from types import TracebackType
from typing import Final

from .diagnose import REJECTED, file_terms
from .errors import C3DError, ReaderCrashed, ReaderOutOfMemory, ReaderTimeout, UnreadableC3D
from .recording import Recording
from .sandbox_child import READY, Target, child_main
from .sandbox_wire import receive_reply

logger = logging.getLogger(__name__)

DEFAULT_TARGET: Final = "services.c3d.load:load_recording"
FALLBACK_TARGET: Final = "services.c3d.load:load_recording_with_fallback_reader"
# Imported once by the fork server so that children start with them loaded,
# plus the target's module. "__main__" as in multiprocessing's default: a
# script's main module is imported there once (under its __name__ guard)
# rather than again in every child.
_PRELOAD: Final = ["__main__", "ctypes", "numpy", "ezc3d"]
_START_TIMEOUT_S: Final = 60.0  # a cold fork server imports numpy and ezc3d first
_EXIT_GRACE_S: Final = 2.0  # how long a retiring child may take to exit before SIGKILL
# Of a file's time budget, the part kept for the fallback reader's retry.
RETRY_SHARE: Final = 0.5
_MESSAGE_LIMIT: Final = 300  # characters of a reader's error message shown to people


@dataclass(slots=True)
class _Child:
    process: BaseProcess
    conn: Connection
    sock: socket.socket  # the same socket as conn, for passing memfds
    tasks: int = 0


def _short(message: str) -> str:
    message = " ".join(message.split())
    return message if len(message) <= _MESSAGE_LIMIT else message[: _MESSAGE_LIMIT - 1] + "…"


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def _target_spec(target: str | Target) -> str:
    if isinstance(target, str):
        module, sep, name = target.partition(":")
        if not (module and sep and name):
            raise ValueError(f"target must look like 'package.module:function', got {target!r}")
        return target
    spec = f"{target.__module__}:{target.__qualname__}"
    if "<" in spec or target.__module__ == "__main__":
        # The child imports the target by name; a lambda, a closure or a
        # function of __main__ cannot be found there.
        raise ValueError(f"target must be a top-level function of an importable module: {spec}")
    return spec


class ReaderSandbox:
    """One persistent child process that parses C3D files on request.

    ``read`` calls are serialised by a lock: the child parses one file at a
    time; use one sandbox per worker thread to parse in parallel. The child
    starts on the first ``read``, is replaced every ``max_tasks_per_child``
    files and after a crash, a timeout or running out of memory.

    Limits: ``timeout_s`` of wall-clock time per file, ``cpu_s`` of CPU time
    per file (to the next whole second: RLIMIT_CPU counts seconds), and
    ``memory_bytes`` of address space for the child (RLIMIT_AS).

    ``target`` is what the child calls: ``"module:function"`` or an importable
    top-level function, taking a path and returning a Recording. When
    ``on_timeout`` names another target, a file that times out is tried once
    more with it, in a second child with the same limits, within what is left
    of the same time budget (the default sandbox retries with the pure-Python
    reader); if that fails too, the timeout is what the caller sees.

    As with every multiprocessing start method but fork, a script that uses a
    sandbox must guard its entry point with ``if __name__ == "__main__":``.
    """

    def __init__(
        self,
        *,
        timeout_s: float = 30.0,
        memory_bytes: int = 4 * 2**30,
        cpu_s: float = 60.0,
        max_tasks_per_child: int = 200,
        target: str | Target = DEFAULT_TARGET,
        on_timeout: str | Target | None = None,
    ) -> None:
        if min(timeout_s, cpu_s, memory_bytes, max_tasks_per_child) <= 0:
            raise ValueError("sandbox limits must be positive")
        self.timeout_s = timeout_s
        self.memory_bytes = memory_bytes
        self.cpu_s = cpu_s
        self.max_tasks_per_child = max_tasks_per_child
        self.target = _target_spec(target)
        self.on_timeout = None if on_timeout is None else _target_spec(on_timeout)
        self._retry: ReaderSandbox | None = None
        self._lock = threading.Lock()
        self._child: _Child | None = None
        self._closed = False

    def __enter__(self) -> ReaderSandbox:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Stop the child. Further ``read`` calls raise RuntimeError."""
        with self._lock:
            self._closed = True
            self._retire()
            if self._retry is not None:
                self._retry.close()

    def read(self, path: str | os.PathLike[str], *, timeout_s: float | None = None) -> Recording:
        """Parse ``path`` in the child; any failure raises a C3DError subclass.

        ``timeout_s`` (default: the sandbox's) is the time allowed for this
        file, the fallback's retry included: the primary reader gets
        ``RETRY_SHARE`` less of it when there is a fallback, and the retry
        what the primary left. A hostile file costs its budget once, not twice.
        """
        budget = self.timeout_s if timeout_s is None else min(timeout_s, self.timeout_s)
        if budget <= 0:
            raise ValueError("a parse needs a positive time budget")
        primary = budget if self.on_timeout is None else budget * (1 - RETRY_SHARE)
        try:
            return self._read_once(path, primary)
        except ReaderTimeout:
            if self.on_timeout is None:
                raise
            # Parsing time is what the budget counts, not starting or stopping
            # children (as for the primary): the retry gets what the primary left.
            remaining = budget - primary
            retry = self._retry_sandbox(self.on_timeout)
            try:
                recording = retry.read(path, timeout_s=remaining)
            except C3DError:
                raise ReaderTimeout(
                    "the C3D readers did not finish within the "
                    f"{budget:.3g} s allowed for this file"
                ) from None
            note = f"the primary reader did not finish within {primary:.3g} s"
            return dataclasses.replace(recording, warnings=(note, *recording.warnings))

    def _retry_sandbox(self, target: str) -> ReaderSandbox:
        with self._lock:
            if self._retry is None:
                self._retry = ReaderSandbox(
                    timeout_s=self.timeout_s,
                    memory_bytes=self.memory_bytes,
                    cpu_s=self.cpu_s,
                    max_tasks_per_child=self.max_tasks_per_child,
                    target=target,
                )
            return self._retry

    def _read_once(self, path: str | os.PathLike[str], timeout_s: float) -> Recording:
        # The child's working directory is not necessarily ours.
        absolute = os.path.abspath(os.fspath(path))
        with self._lock:
            if self._closed:
                raise RuntimeError("this ReaderSandbox is closed")
            child = self._live_child()
            child.tasks += 1
            try:
                kind, value = self._exchange(child, absolute, timeout_s)
            except BaseException:
                # Whatever interrupted the exchange (a KeyboardInterrupt, say)
                # left a reply in flight that would answer the next request.
                self._kill()
                raise
            if kind == "oom" or child.tasks >= self.max_tasks_per_child:
                # Recycling bounds whatever the native reader leaks; a child
                # that ran out of memory exits by itself.
                self._retire()
            return self._outcome(kind, value, absolute)

    # -- with the lock held --

    def _live_child(self) -> _Child:
        child = self._child
        if child is not None and not child.process.is_alive():
            # Killed while idle (by the OOM killer, an operator): not the next
            # file's doing, so start afresh rather than report a crash.
            logger.warning("C3D reader died while idle; restarting it")
            self._kill()
            child = None
        return child or self._start()

    def _exchange(self, child: _Child, path: str, timeout_s: float) -> tuple[str, object]:
        try:
            child.conn.send_bytes(os.fsencode(path))
            answered = child.conn.poll(timeout_s)
        except OSError:  # died before taking the request; the read below says how
            answered = True
        if not answered:
            self._kill()
            logger.warning(
                "C3D reader timed out",
                extra={"c3d_path": path, "timeout_s": timeout_s, "target": self.target},
            )
            raise ReaderTimeout(f"the C3D reader did not finish within {timeout_s:.3g} s")
        try:
            return receive_reply(child.conn, child.sock)
        except (EOFError, OSError):
            raise self._crashed(child, path) from None
        except Exception as exc:
            raise UnreadableC3D(f"the C3D reader sent back an invalid result ({exc})") from None

    def _start(self) -> _Child:
        ctx = get_context("forkserver")
        # Takes effect only before the fork server starts; it is shared by the
        # whole process, so later sandboxes reuse what the first one preloaded.
        ctx.set_forkserver_preload([*_PRELOAD, self.target.partition(":")[0]])
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        process = ctx.Process(
            target=child_main,
            args=(child_conn, self.target, self.memory_bytes, self.cpu_s),
            name="c3d-reader",
            daemon=True,
        )
        process.start()
        child_conn.close()  # so that the child's death reads as EOF here
        sock = socket.fromfd(parent_conn.fileno(), socket.AF_UNIX, socket.SOCK_STREAM)
        self._child = _Child(process=process, conn=parent_conn, sock=sock)
        # Wait until the child is ready, so that start-up (slow the first time)
        # does not eat into the time allowed for parsing.
        try:
            hello = parent_conn.recv_bytes() if parent_conn.poll(_START_TIMEOUT_S) else None
        except (EOFError, OSError):
            hello = b"the child exited during start-up"
        if hello != READY:
            self._kill()
            if hello is None:
                raise ReaderTimeout(f"the C3D reader did not start within {_START_TIMEOUT_S:g} s")
            # A missing or broken reader module is a deployment bug, not a
            # property of the file: let it surface as one.
            reason = hello.decode(errors="replace")
            raise RuntimeError(f"cannot start the C3D reader {self.target}: {reason}")
        return self._child

    def _retire(self) -> None:
        """Ask the child to exit, and make sure it has."""
        child, self._child = self._child, None
        if child is None:
            return
        with contextlib.suppress(OSError):
            child.conn.send_bytes(b"")
        child.sock.close()
        child.conn.close()
        child.process.join(_EXIT_GRACE_S)
        if child.process.exitcode is None:
            child.process.kill()
            child.process.join()
        child.process.close()

    def _kill(self) -> None:
        if self._child is not None:
            self._child.process.kill()
        self._retire()

    def _crashed(self, child: _Child, path: str) -> C3DError:
        child.process.join(_EXIT_GRACE_S)
        code = child.process.exitcode
        self._kill()
        logger.warning("C3D reader died", extra={"c3d_path": path, "exitcode": code})
        if code is not None and code < 0:
            if -code == signal.SIGXCPU:
                return ReaderTimeout(
                    f"the C3D reader used more than its CPU time limit of {self.cpu_s:g} s"
                )
            return ReaderCrashed(f"the C3D reader crashed on this file ({_signal_name(-code)})")
        return ReaderCrashed(f"the C3D reader exited unexpectedly on this file (exit code {code})")

    def _outcome(self, kind: str, value: object, path: str) -> Recording:
        if kind == "ok" and isinstance(value, Recording):
            return value
        if kind == "c3d" and isinstance(value, C3DError):
            raise value
        if kind == "oom":
            raise ReaderOutOfMemory(
                f"reading this file needed more than {self.memory_bytes / 2**30:g} GiB of memory"
            )
        if kind == "fail" and isinstance(value, tuple) and len(value) == 3:
            error_type, message, child_traceback = (str(part) for part in value)
            logger.warning(
                "C3D reader raised %s",
                error_type,
                extra={
                    "c3d_path": path,
                    "error_type": error_type,
                    "error_message": message,
                    "child_traceback": child_traceback,
                },
            )
            # The raw text is in the log above; the client hears what it means for the file.
            detail = file_terms(_short(message)) or error_type
            raise UnreadableC3D(f"{REJECTED}{detail}")
        raise UnreadableC3D(f"the C3D reader sent back an invalid result ({kind})")


# --- module-level convenience -----------------------------------------------

_default: ReaderSandbox | None = None
_default_lock = threading.Lock()


def default_sandbox() -> ReaderSandbox:
    """The process-wide sandbox with default limits, created on first use."""
    global _default
    with _default_lock:
        if _default is None:
            _default = ReaderSandbox(on_timeout=FALLBACK_TARGET)
            atexit.register(_default.close)
        return _default


def read_c3d(path: str | os.PathLike[str], *, sandbox: ReaderSandbox | None = None) -> Recording:
    """Read a C3D file into a Recording, in ``sandbox`` or the default one."""
    return (sandbox or default_sandbox()).read(path)


__all__ = ["DEFAULT_TARGET", "FALLBACK_TARGET", "ReaderSandbox", "default_sandbox", "read_c3d"]
