"""Tenant B's upload latency while tenant A keeps 4 hostile uploads in flight.

    python benchmarks/bench_parse_fairness.py [--uploads N]

Starts the real stack (PostgreSQL, Redis, uvicorn, a worker) with the
settings of ``tests/e2e/fairness.py`` (2 parse slots, 1 per tenant), finds
files that spin the reader by mutating a real gait file (``tests/hostile_c3d.py``),
then times B's uploads of distinct valid gait files twice in the same run:
alone (the baseline) and while A keeps 4 hostile uploads in flight, each
replaced by another as soon as it is answered. Prints p50/p95/max of both and
the ratio of the p95s. Also prints the corpus's parse time per MB fit (through
the sandbox), the basis of the parse budget's formula.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from services.c3d import ReaderSandbox
from services.c3d.errors import C3DError
from services.c3d.sandbox import FALLBACK_TARGET
from tests.e2e.client import keyed_client, make_key
from tests.e2e.fairness import FAIR_ENV, gait_files, timed_uploads
from tests.e2e.stack import running_stack
from tests.hostile_c3d import spinning_file

REPO = Path(__file__).resolve().parents[1]
CORPUS = Path(os.environ.get("C3DSIM_CORPUS", REPO.parent / "shared" / "c3d"))
HOSTILE_IN_FLIGHT = 4


def _percentiles(seconds: list[float]) -> str:
    p50, p95 = np.percentile(seconds, [50, 95])
    return f"p50 {p50 * 1e3:7.0f} ms  p95 {p95 * 1e3:7.0f} ms  max {max(seconds) * 1e3:7.0f} ms"


def _parse_fit() -> None:
    files = sorted(p for p in CORPUS.rglob("*") if p.suffix.lower() == ".c3d")
    sizes, walls = [], []
    with ReaderSandbox(timeout_s=60, on_timeout=FALLBACK_TARGET) as box:
        box.read(CORPUS / "kineticstoolkit/data/c3d_test_suite/Sample01/Eb015pi.c3d")
        for path in files:
            started = time.perf_counter()
            try:
                box.read(path)
            except C3DError:
                continue
            walls.append(time.perf_counter() - started)
            sizes.append(path.stat().st_size / 2**20)
    slope, intercept = np.polyfit(sizes, walls, 1)
    worst = max(w / (0.05 + 0.03 * s) for s, w in zip(sizes, walls, strict=True))
    print(
        f"corpus parse (sandbox, {len(walls)} files, max {max(sizes):.1f} MB): "
        f"{slope * 1e3:.0f} ms/MB + {intercept * 1e3:.0f} ms; slowest file "
        f"{max(walls):.2f} s; worst / (50 ms + 30 ms/MB) = {worst:.1f}"
    )
    budget = [float(FAIR_ENV["C3DSIM_PARSE_FLOOR_S"]) + 0.5 * s for s in sizes]
    margin = min(b / w for b, w in zip(budget, walls, strict=True))
    print(f"budget (3 s + 0.5 s/MB) over the slowest file's time, smallest margin: {margin:.1f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--uploads", type=int, default=40, help="B's uploads per phase")
    args = parser.parse_args()
    _parse_fit()
    with tempfile.TemporaryDirectory(prefix="bench-fair-") as tmp:
        base = Path(tmp)
        spinner = spinning_file(CORPUS, base)
        valid = gait_files(CORPUS, 2 * args.uploads)
        if len(valid) < 2 * args.uploads:
            raise SystemExit(f"the corpus has {len(valid)} distinct gait files; ask for fewer")
        with running_stack(base / "stack", env=FAIR_ENV) as stack:
            key_a = make_key(stack.database_url, "bench-a")
            key_b = make_key(stack.database_url, "bench-b")
            with keyed_client(stack.url, key_b) as tenant_b:
                # The sandboxes start on first use: warm them outside the timing.
                warm = valid[-1]
                tenant_b.post("/v1/recordings", files={"file": (warm.name, warm.read_bytes())})
                alone = [s for s, _ in timed_uploads(tenant_b, valid[: args.uploads])]
                stop = threading.Event()
                answered: list[int] = []
                counter = iter(range(1, 1_000_000))
                lock = threading.Lock()

                def flood() -> None:
                    with keyed_client(stack.url, key_a, timeout_s=120) as tenant_a:
                        while not stop.is_set():
                            with lock:
                                n = next(counter)
                            data = spinner + n.to_bytes(4, "little")  # distinct bytes each time
                            response = tenant_a.post(
                                "/v1/recordings", files={"file": (f"h{n}.c3d", data)}
                            )
                            answered.append(response.status_code)

                threads = [threading.Thread(target=flood) for _ in range(HOSTILE_IN_FLIGHT)]
                for thread in threads:
                    thread.start()
                time.sleep(1.0)  # A's first files are in the reader
                flooded = [s for s, _ in timed_uploads(tenant_b, valid[args.uploads : -1])]
                stop.set()
                for thread in threads:
                    thread.join()
    print(f"B alone ({len(alone)} uploads): {_percentiles(alone)}")
    print(
        f"B with A's 4 hostile uploads in flight ({len(flooded)} uploads): {_percentiles(flooded)}"
    )
    codes = {code: answered.count(code) for code in sorted(set(answered))}
    print(f"A's hostile uploads answered meanwhile: {codes}")
    ratio = float(np.percentile(flooded, 95) / np.percentile(alone, 95))
    print(
        f"p95 with A's flood / p95 alone: {ratio:.2f}; median B {statistics.median(flooded):.3f} s"
    )


if __name__ == "__main__":
    main()
