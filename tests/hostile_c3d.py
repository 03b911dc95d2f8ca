"""Hostile C3D files, found by mutating a real gait file with a fixed seed (never committed).

A few random bytes written into the header and parameter section of a real
file now and then make ezc3d and the fallback reader spin without end. The
hunt tries mutations in a seeded order, each in a sandbox with a short limit,
and keeps those that still spin with a longer one: readers that merely work
slowly are not hostile. What it finds is cached for the rest of the process.
"""

from __future__ import annotations

import random
from functools import lru_cache
from pathlib import Path
from typing import Final

from services.c3d import ReaderSandbox
from services.c3d.errors import C3DError, ReaderTimeout

SOURCE: Final = "c3d-parser/tests/data/Sydney/dynamic/S4-AMGait03.c3d"  # a 690 KB gait trial
SEED: Final = 2
_TRIES: Final = 2000
# Some mutations make ezc3d allocate for a few seconds and then fail: slow,
# not hostile. One still reading after the last limit is spinning; the
# shorter ones first keep the slow ones cheap to rule out.
_LIMITS_S: Final = (1.0, 3.0, 10.0)


def _mutate(data: bytes, rng: random.Random) -> bytes:
    parameters = (data[0] - 1) * 512
    end = parameters + data[parameters + 2] * 512  # header and parameter blocks
    out = bytearray(data)
    for _ in range(rng.randint(1, 24)):
        out[rng.randrange(0, end)] = rng.randrange(256)
    return bytes(out)


def _spins(box: ReaderSandbox, path: Path, timeout_s: float) -> bool:
    try:
        box.read(path, timeout_s=timeout_s)
    except ReaderTimeout:
        return True
    except C3DError:
        return False
    return False


@lru_cache(maxsize=4)
def spinning_file(corpus: Path, workdir: Path) -> bytes:
    """The first mutation of SOURCE (in SEED's order) that spins past both limits."""
    data = (corpus / SOURCE).read_bytes()
    rng = random.Random(SEED)
    path = workdir / "candidate.c3d"
    # The primary reader alone: the fallback may fail fast on what ezc3d spins on.
    with ReaderSandbox(timeout_s=max(_LIMITS_S)) as box:
        for _ in range(_TRIES):
            candidate = _mutate(data, rng)
            path.write_bytes(candidate)
            if all(_spins(box, path, limit) for limit in _LIMITS_S):
                return candidate
    raise AssertionError(f"no mutation of {SOURCE} in {_TRIES} spins the reader")


def hostile_files(corpus: Path, workdir: Path, count: int) -> list[bytes]:
    """``count`` distinct files that spin the reader: the spinning one, its last data byte varied.

    The last byte is a sample in the data section, which the spin (in the
    parameters) never reaches; distinct bytes mean distinct hashes, so none
    is answered from storage.
    """
    spinner = spinning_file(corpus, workdir)
    return [spinner[:-1] + bytes([(spinner[-1] + i) % 256]) for i in range(count)]
