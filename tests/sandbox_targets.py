"""Functions the sandbox's child runs in tests: each misbehaves in one way.

They live in an importable module because the child imports its target by name.
"""

from __future__ import annotations

import ctypes
import os
import signal
import time
from collections.abc import Callable

import numpy as np

from services.c3d.errors import UnknownUnits
from services.c3d.recording import Recording


def _recording(positions_mm: np.ndarray, warnings: tuple[str, ...] = ()) -> Recording:
    markers = positions_mm.shape[1]
    labels = tuple(f"M{i}" for i in range(markers))
    return Recording(
        positions_mm=positions_mm,
        labels=labels,
        match_keys=labels,
        rate_hz=100.0,
        first_frame=1,
        units="mm",
        warnings=warnings,
    )


def small_recording(path: str) -> Recording:
    """Two frames of one marker; the path comes back as the only warning."""
    return _recording(np.arange(6, dtype=np.float64).reshape(2, 1, 3), warnings=(path,))


def large_recording(path: str) -> Recording:
    """About 4.5 MB of positions, the size of a long capture."""
    return _recording(np.random.default_rng(0).normal(size=(4000, 47, 3)))


def ezc3d_recording(path: str) -> Recording:
    """The bare ezc3d parse, without the project's interpretation on top."""
    import ezc3d

    c3d = ezc3d.c3d(path)
    points = np.ascontiguousarray(c3d["data"]["points"][:3].transpose(2, 1, 0), dtype=np.float64)
    return _recording(points)


def segfault(path: str) -> Recording:
    ctypes.string_at(0)  # reads address 0: SIGSEGV, as a native reader bug would
    raise AssertionError("unreachable")


def abort(path: str) -> Recording:
    os.abort()


def exit_quietly(path: str) -> Recording:
    os._exit(3)


def sleep_forever(path: str) -> Recording:
    while True:
        time.sleep(3600)


def slow_recording(path: str) -> Recording:
    time.sleep(1.0)
    return small_recording(path)


def spin_forever(path: str) -> Recording:
    while True:
        pass


def allocate_too_much(path: str) -> Recording:
    # More than any memory limit the tests set; untouched pages would be
    # free without RLIMIT_AS, so this only fails inside the sandbox.
    blob = bytearray(16 * 2**30)
    return _recording(np.zeros((1, 1, 3)), warnings=(str(len(blob)),))


def raise_typed(path: str) -> Recording:
    raise UnknownUnits("POINT:UNITS is 'furlong', which cannot be converted to millimetres")


def raise_value_error(path: str) -> Recording:
    raise ValueError("the third parameter block is inconsistent\nsecond line")


def return_forbidden(path: str) -> Recording:
    return os.system  # type: ignore[return-value]


def open_descriptors(path: str) -> Recording:
    """What the child has open, as warnings: one ``fd -> target`` per descriptor."""
    opened = []
    for fd in sorted(int(name) for name in os.listdir("/proc/self/fd")):
        try:
            opened.append(f"{fd} -> {os.readlink(f'/proc/self/fd/{fd}')}")
        except OSError:
            continue  # the descriptor listdir itself used
    return _recording(np.zeros((1, 1, 3)), warnings=tuple(opened))


def report_signal_and_limits(path: str) -> Recording:
    """The child's SIGINT disposition and resource limits, as warnings."""
    import resource

    disposition = signal.getsignal(signal.SIGINT)
    return _recording(
        np.zeros((1, 1, 3)),
        warnings=(
            f"sigint={disposition}",
            f"as={resource.getrlimit(resource.RLIMIT_AS)[0]}",
            f"cpu={resource.getrlimit(resource.RLIMIT_CPU)[0]}",
            f"core={resource.getrlimit(resource.RLIMIT_CORE)[0]}",
            f"pid={os.getpid()}",
        ),
    )


_BEHAVIOURS: dict[str, Callable[[str], Recording]] = {
    "segfault": segfault,
    "abort": abort,
    "exit": exit_quietly,
    "sleep": sleep_forever,
    "slow": slow_recording,
    "spin": spin_forever,
    "allocate": allocate_too_much,
    "typed": raise_typed,
    "value_error": raise_value_error,
    "forbidden": return_forbidden,
    "descriptors": open_descriptors,
    "limits": report_signal_and_limits,
    "large": large_recording,
}


def by_name(path: str) -> Recording:
    """Behave as the file's stem says ("segfault.c3d" crashes), else read fine."""
    stem = os.path.splitext(os.path.basename(path))[0]
    return _BEHAVIOURS.get(stem, small_recording)(path)
