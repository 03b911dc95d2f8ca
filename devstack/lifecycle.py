"""Children that do not outlive the process that started them, however it ends.

A runner killed with SIGKILL runs no cleanup: without help its API, workers
and servers keep running, orphaned, holding ports and data directories. On
Linux the kernel can signal a child when its parent dies (``PR_SET_PDEATHSIG``);
``die_with_parent`` arms that in the child between fork and exec. Processes that
daemonise (PostgreSQL's postmaster, via pg_ctl) leave that tie behind: the
embedded PostgreSQL has a guard process of its own (``devstack.guard``).
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
from collections.abc import Callable

_PR_SET_PDEATHSIG = 1


def _prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
    except OSError:
        return None
    prctl: Callable[..., int] | None = getattr(libc, "prctl", None)
    return prctl


# Looked up once in the parent: the child between fork and exec should do as
# little as it can (no imports, no allocation beyond the call).
_PRCTL = _prctl()


def die_with_parent(sig: signal.Signals = signal.SIGTERM) -> Callable[[], None]:
    """A ``preexec_fn``: the child gets ``sig`` when the process spawning it ends.

    The signal follows the spawning *thread*: spawn from the main thread. If the
    parent is already gone by the time the child arms it (the race between fork
    and prctl), the child sends the signal to itself at once.
    """
    parent = os.getpid()
    prctl = _PRCTL

    def arm() -> None:
        if prctl is None:
            return
        prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0)
        if os.getppid() != parent:
            os.kill(os.getpid(), sig)

    return arm


def supported() -> bool:
    """Whether ``die_with_parent`` does anything on this platform (Linux only)."""
    return _PRCTL is not None
