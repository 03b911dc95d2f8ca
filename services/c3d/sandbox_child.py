"""The sandbox's child: limits itself, then parses one file per request until told to stop."""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import resource
import signal
import socket
import traceback
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Final

from .errors import C3DError
from .recording import Recording
from .sandbox_wire import send_reply

Target = Callable[[str], Recording]
READY: Final = b"ready"


def _die_with_parent() -> None:
    # The child's parent is the fork server, which exits with our process;
    # without this a child stuck in a hang would outlive both.
    with contextlib.suppress(OSError, AttributeError):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)


def _limit_memory(memory_bytes: int) -> None:
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    if hard != resource.RLIM_INFINITY:
        memory_bytes = min(memory_bytes, hard)
    resource.setrlimit(resource.RLIMIT_AS, (memory_bytes, hard))
    # A crash must not spend seconds writing a core file of a big address space.
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))


def _limit_cpu(cpu_s: float) -> None:
    # RLIMIT_CPU counts the whole life of the process in whole seconds, so
    # each task gets its budget on top of what earlier tasks used. Past the
    # soft limit the kernel sends SIGXCPU, whose default action ends the child.
    usage = resource.getrusage(resource.RUSAGE_SELF)
    soft = math.ceil(usage.ru_utime + usage.ru_stime + cpu_s)
    _, hard = resource.getrlimit(resource.RLIMIT_CPU)
    if hard != resource.RLIM_INFINITY:
        soft = min(soft, hard)
    resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))


def _resolve(spec: str) -> Target:
    module, _, name = spec.partition(":")
    obj: Any = importlib.import_module(module)
    for part in name.split("."):
        obj = getattr(obj, part)
    if not callable(obj):
        raise TypeError(f"{spec} is not callable")
    return obj  # type: ignore[no-any-return]


def _run_one(target: Target, path: str) -> tuple[str, object]:
    try:
        return ("ok", target(path))
    except C3DError as exc:
        return ("c3d", exc)
    except MemoryError:
        return ("oom", None)
    except Exception as exc:
        if "bad_alloc" in str(exc):  # SWIG turns ezc3d's std::bad_alloc into RuntimeError
            return ("oom", None)
        return ("fail", (type(exc).__name__, str(exc), traceback.format_exc()))


def child_main(conn: Connection, spec: str, memory_bytes: int, cpu_s: float) -> None:
    # Ctrl-C in a terminal reaches the whole process group; the parent decides
    # when this child stops.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    _limit_memory(memory_bytes)
    try:
        target = _resolve(spec)
    except Exception as exc:
        conn.send_bytes(f"{type(exc).__name__}: {exc}".encode())
        return
    sock = socket.fromfd(conn.fileno(), socket.AF_UNIX, socket.SOCK_STREAM)
    conn.send_bytes(READY)
    while True:
        try:
            request = conn.recv_bytes()
        except EOFError:
            return
        if not request:  # the parent retires this child
            return
        _limit_cpu(cpu_s)
        reply = _run_one(target, os.fsdecode(request))
        send_reply(conn, sock, reply)
        if reply[0] == "oom":
            return  # a heap that ran out once is not worth reusing
        # Free the recording now, not when the next one replaces it, so the
        # next parse reuses its memory instead of faulting in fresh pages.
        del reply
