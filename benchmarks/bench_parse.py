"""What the sandbox costs: parse time per MB in-process and in the sandbox.

    python benchmarks/bench_parse.py [--repeat N] [FILE ...]

FILE paths are relative to the corpus (C3DSIM_CORPUS, default ../shared/c3d).
Each file is parsed by ``services.c3d.load.load_recording``, directly and
through a ``ReaderSandbox`` whose child is already running, alternately so
that machine noise hits both alike; medians of ``--repeat`` pairs are shown.
The first sandboxed call, which also forks the child, is timed separately.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from services.c3d.load import load_recording
from services.c3d.sandbox import ReaderSandbox

REPO = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("C3DSIM_CORPUS", REPO.parent / "shared" / "c3d"))
FILES = [
    "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d",
    "btkdata/Input/C3DSamples/others/FunctionalWalk.c3d",
    "ezc3d-testFiles/Vicon.c3d",
    "nimblephysics/data/c3d/squat.c3d",
    "gaitalytics/tests/treadmill_events.c3d",
    "c3dio/tests/c3d_org_samples/sample_00/Advanced Realtime Tracking GmbH/arthuman-sample.c3d",
]


def _ms(run: Callable[[], object]) -> float:
    started = time.perf_counter()
    run()
    return (time.perf_counter() - started) * 1e3


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", default=FILES)
    parser.add_argument("--repeat", type=int, default=15)
    args = parser.parse_args(argv)

    header = (
        f"{'file':<28} {'MB':>5} {'array MB':>8} {'in-proc ms':>10} {'sandbox ms':>10} "
        f"{'in-proc ms/MB':>13} {'sandbox ms/MB':>13} {'ratio':>6} {'overhead ms':>11} "
        f"{'1st call ms':>11}"
    )
    print(header)
    total_plain = total_boxed = total_mb = 0.0
    for relative in args.files:
        path = CORPUS / relative
        mb = path.stat().st_size / 1e6
        recording = load_recording(path)  # warm the page cache and the imports
        array_mb = recording.positions_mm.nbytes / 1e6
        with ReaderSandbox() as sandbox:
            first = _ms(partial(sandbox.read, path))
            pairs = [
                (_ms(partial(load_recording, path)), _ms(partial(sandbox.read, path)))
                for _ in range(args.repeat)
            ]
        plain = statistics.median(p for p, _ in pairs)
        boxed = statistics.median(b for _, b in pairs)
        overhead = statistics.median(b - p for p, b in pairs)
        total_plain, total_boxed, total_mb = total_plain + plain, total_boxed + boxed, total_mb + mb
        print(
            f"{Path(relative).name[:28]:<28} {mb:5.2f} {array_mb:8.2f} {plain:10.1f} {boxed:10.1f} "
            f"{plain / mb:13.1f} {boxed / mb:13.1f} {boxed / plain:6.3f} {overhead:11.1f} "
            f"{first:11.1f}"
        )
    print(
        f"{'all files':<28} {total_mb:5.2f} {'':>8} {total_plain:10.1f} {total_boxed:10.1f} "
        f"{total_plain / total_mb:13.1f} {total_boxed / total_mb:13.1f} "
        f"{total_boxed / total_plain:6.3f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
