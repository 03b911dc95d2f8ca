"""What SPM over cycles adds to a comparison: 50 markers x 10 cycles per recording.

    python benchmarks/bench_spm.py [--runs 3]

The data: the treadmill walk (``gaitalytics/tests/treadmill_events.c3d``, 10
right gait cycles, 101 points), its first 50 markers. The reference is its 10
cycles; the candidate the same 10 in another order with a smooth seeded noise
(SD ~1 mm) and a 10 mm bump on every marker's vertical at 40-60 %, so that
clusters exist and are inferred. Measured in the same run:

1. the baseline: ``analyse`` with cycles from events (what a comparison costs
   today, without SPM), median of ``--runs``;
2. ``spm_compare`` with ``hotellings2`` (the default) and with ``ttest2``, and
   spm1d's T2 called as its documentation shows (``hotellings2(A, B).inference``)
   on the same markers, median of ``--runs``, ratio to the baseline and the 4 s target;
3. where the time of one marker's T2 test goes: the statistic (spm1d's per-node
   T2 and the smoothness estimate), the RFT threshold search, the rest of the
   inference (clusters and their p values);
4. the threshold as ``spm.threshold`` finds it (a bracketing root search on
   spm1d's own RFT function), its time and its largest difference from spm1d's;
   and whether thresholds could be cached instead: how many distinct (df, resel
   counts, nodes) keys the 50 markers have (a threshold depends on nothing else);
5. the one-off cost of importing spm1d (and its matplotlib) on top of the
   pipeline's own imports, in a fresh interpreter, CPU seconds;
6. the whole comparison as the worker runs it, ``analyse`` with cycles, without
   and with the ``spm`` option (T2 and t), median of ``--runs`` each, in the
   same run: the seconds ``spm`` adds (target <= 4 s) and how much of them is
   the threshold search (``spm.threshold``, timed by wrapping it) against the
   rest (spm1d's statistic and smoothness, the clusters; the decomposition runs
   in every comparison with cycles, so in both);
7. a worker child's start, in a fresh interpreter: ``worker.app._init_child``
   (dummy database and Redis URLs, never connected: nothing connects before a
   task; the blobs in a temporary directory), then
   whether spm1d is in ``sys.modules`` before the first comparison, and the
   first and second comparisons with ``spm`` timed (equal: nothing is imported
   per comparison).

Not part of the test suite: it asserts nothing about speed, it prints.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.analysis import spm
from services.analysis.cycles import cycles_from_events, normalise_cycles
from services.analysis.pipeline import analyse
from services.analysis.spm import spm_compare, threshold, warm_up
from services.c3d.load import load_recording
from services.c3d.recording import Recording
from services.indicators import warm_up as warm_up_kernel
from services.options import parse_options

MARKERS = 50
TARGET_S = 4.0
CORPUS = Path(os.environ.get("C3DSIM_CORPUS", Path(__file__).resolve().parents[2] / "shared/c3d"))
TREADMILL = CORPUS / "gaitalytics/tests/treadmill_events.c3d"


def _cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _median(call: Callable[[], object], runs: int) -> tuple[float, float]:
    """Median wall and CPU seconds of ``runs`` calls."""
    walls, cpus = [], []
    for _ in range(runs):
        wall, cpu = time.perf_counter(), _cpu()
        call()
        walls.append(time.perf_counter() - wall)
        cpus.append(_cpu() - cpu)
    return statistics.median(walls), statistics.median(cpus)


def _candidate(recording: Recording) -> Recording:
    """The same walk, its cycles' data perturbed smoothly (see the module docstring)."""
    rng = np.random.default_rng(14)
    positions = recording.positions_mm.copy()
    frames = positions.shape[0]
    kernel = np.hanning(41)
    kernel /= np.sqrt((kernel**2).sum())
    noise = rng.normal(0.0, 1.0, positions.shape)
    for m in range(positions.shape[1]):
        for a in range(3):
            positions[:, m, a] += np.convolve(noise[:, m, a], kernel, mode="same")
    for cycle in cycles_from_events(recording).cycles:
        f = np.arange(cycle.start, cycle.end + 1)
        s = (100.0 * (f - cycle.start) / (cycle.end - cycle.start) - 40.0) / 20.0
        inside = (s >= 0) & (s <= 1)
        positions[f[inside], :, 2] += 10.0 * 0.5 * (1 - np.cos(2 * np.pi * s[inside]))[:, None]
    del frames
    return dataclasses.replace(recording, positions_mm=positions)


def _import_cost() -> tuple[float, float]:
    """CPU seconds to import the pipeline, and spm1d on top of it, in a fresh interpreter."""
    code = (
        "import resource\n"
        "def cpu():\n"
        "    u = resource.getrusage(resource.RUSAGE_SELF); return u.ru_utime + u.ru_stime\n"
        "import services.analysis.pipeline\n"
        "a = cpu()\n"
        "import spm1d\n"
        "print(a, cpu() - a)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True
    ).stdout.split()
    return float(out[0]), float(out[1])


def _breakdown(reference: np.ndarray, candidate: np.ndarray) -> None:
    import spm1d

    markers = reference.shape[2]
    stat = theirs = mine = inference = 0.0
    worst = 0.0
    keys = set()
    for m in range(markers):
        a, b = reference[:, :, m], candidate[:, :, m]
        t0 = _cpu()
        raw = spm1d.stats.hotellings2(a, b)
        t1 = _cpu()
        spm1d_zstar = float(raw._isf(0.05, True))  # the threshold alone, as inference() finds it
        t2 = _cpu()
        our_zstar = threshold(raw, 0.05)
        t3 = _cpu()
        raw.inference(0.05)
        t4 = _cpu()
        stat += t1 - t0
        theirs += t2 - t1
        mine += t3 - t2
        inference += t4 - t3
        worst = max(worst, abs(our_zstar - spm1d_zstar) / spm1d_zstar)
        keys.add((tuple(raw.df), tuple(float(r) for r in raw.resels), raw.Q))
    per = 1000.0 / markers
    rest = max(0.0, inference - theirs)
    total = stat + inference
    print(f"\nOne marker's T2 test through spm1d's own inference(), CPU ms (mean of {markers}):")
    print(f"  statistic + smoothness (hotellings2): {stat * per:6.1f}  ({stat / total:.0%})")
    print(f"  RFT threshold search (Nelder-Mead)  : {theirs * per:6.1f}  ({theirs / total:.0%})")
    print(f"  clusters and their p values         : {rest * per:6.1f}  ({rest / total:.0%})")
    print(
        f"The threshold by services.analysis.spm.threshold (Brent on spm1d's RFT function): "
        f"{mine * per:.1f} ms; largest relative difference from spm1d's {worst:.1e}."
    )
    print(
        f"Distinct threshold keys (df, resels, nodes) over the {markers} markers: "
        f"{len(keys)}; a cache keyed on them would hit {markers - len(keys)} times."
    )


def _pair() -> tuple[Recording, Recording]:
    """The treadmill walk's first 50 markers and its perturbed copy (module docstring)."""
    whole = load_recording(TREADMILL)
    recording = dataclasses.replace(
        whole,
        positions_mm=np.ascontiguousarray(whole.positions_mm[:, :MARKERS]),
        labels=whole.labels[:MARKERS],
        match_keys=whole.match_keys[:MARKERS],
    )
    return recording, _candidate(recording)


# All 50 compared: the walk's model points (joint centres) count as markers here.
CYCLES: dict[str, object] = {
    "schema_version": 2,
    "cycles": {"mode": "events"},
    "markers": {"model_points": "keep"},
}


def _with_spm(test: str) -> dict[str, object]:
    return {**CYCLES, "spm": {"test": test}}


class _ThresholdClock:
    """Wraps ``spm.threshold`` (looked up by name at each call) to add up its CPU time."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self.calls = 0
        self._original = spm.threshold

    def __enter__(self) -> _ThresholdClock:
        def timed(raw: object, alpha: float) -> float:
            start = _cpu()
            try:
                return self._original(raw, alpha)
            finally:
                self.seconds += _cpu() - start
                self.calls += 1

        spm.threshold = timed  # type: ignore[assignment]
        return self

    def __exit__(self, *_: object) -> None:
        spm.threshold = self._original  # type: ignore[assignment]


def _whole_comparisons(recording: Recording, candidate: Recording, runs: int) -> None:
    base = parse_options(CYCLES)
    base_wall, base_cpu = _median(lambda: analyse(recording, candidate, base), runs)
    print(f"\nThe whole comparison (analyse, cycles from events), median of {runs}:")
    print(f"{'case':<30}{'wall s':>9}{'cpu s':>9}{'added wall s':>14}{'added cpu s':>13}")
    print(f"{'without spm':<30}{base_wall:>9.2f}{base_cpu:>9.2f}")
    for test in ("hotellings2", "ttest2"):
        options = parse_options(_with_spm(test))
        wall, cpu = _median(lambda options=options: analyse(recording, candidate, options), runs)
        print(
            f"{'with spm ' + test:<30}{wall:>9.2f}{cpu:>9.2f}{wall - base_wall:>14.2f}"
            f"{cpu - base_cpu:>13.2f}   (target <= {TARGET_S:g} s added)"
        )
        with _ThresholdClock() as clock:
            start = _cpu()
            analyse(recording, candidate, options)
            total = _cpu() - start
        added = max(total - base_cpu, 1e-9)
        print(
            f"  of the added CPU ({added:.2f} s): threshold search {clock.seconds:.2f} s "
            f"({clock.seconds / added:.0%}, {clock.calls} searches), the rest "
            f"{added - clock.seconds:.2f} s (spm1d's statistic and smoothness, the clusters; "
            "the decomposition is in both)"
        )


def _worker_child() -> None:
    """Section 7, run in a fresh interpreter: a worker child's start, then two comparisons."""
    before = {name: name in sys.modules for name in ("spm1d", "matplotlib")}
    import worker.app

    start = time.perf_counter()
    worker.app._init_child()
    started_s = time.perf_counter() - start
    loaded = "spm1d" in sys.modules
    recording, candidate = _pair()
    options = parse_options(_with_spm("hotellings2"))
    times = []
    for _ in range(2):
        wall = time.perf_counter()
        analyse(recording, candidate, options)
        times.append(time.perf_counter() - wall)
    print(json.dumps({"before": before, "start_s": started_s, "loaded": loaded, "times": times}))


def _worker_start() -> None:
    data_dir = tempfile.mkdtemp(prefix="bench-spm-")
    environment = {
        **os.environ,
        # worker.app refuses to load without them; nothing connects until a task runs.
        "DATABASE_URL": "postgresql+psycopg://bench@127.0.0.1:1/bench",
        "REDIS_URL": "redis://127.0.0.1:1/0",
        "C3DSIM_DATA_DIR": data_dir,
    }
    done = subprocess.run(
        [sys.executable, __file__, "--as-worker-child"],
        check=True,
        capture_output=True,
        text=True,
        env=environment,
        cwd=Path(__file__).resolve().parents[1],
    )
    shutil.rmtree(data_dir, ignore_errors=True)
    found = json.loads(done.stdout.splitlines()[-1])
    first, second = found["times"]
    print(
        f"\nA worker child: spm1d imported before its start {found['before']['spm1d']}; "
        f"_init_child took {found['start_s']:.2f} s; spm1d in sys.modules before the first "
        f"comparison: {found['loaded']}; first comparison with spm {first:.2f} s, "
        f"second {second:.2f} s"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--as-worker-child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.as_worker_child:
        _worker_child()
        return
    _worker_start()

    pipeline_cpu, spm1d_cpu = _import_cost()
    print(f"import cost, CPU s: the pipeline {pipeline_cpu:.2f}; spm1d on top {spm1d_cpu:.2f}")
    warm_up_kernel()
    print(f"spm.warm_up() in this process: {warm_up():.2f} s")

    recording, candidate = _pair()
    cycles = cycles_from_events(recording).cycles
    reference_stack = normalise_cycles(recording.positions_mm, cycles)
    candidate_stack = normalise_cycles(candidate.positions_mm, cycles)[::-1]
    print(
        f"{MARKERS} markers, {len(reference_stack)} + {len(candidate_stack)} cycles, "
        f"{reference_stack.shape[1]} points"
    )

    options = parse_options(CYCLES)
    base_wall, base_cpu = _median(lambda: analyse(recording, candidate, options), args.runs)
    print(f"\n{'case':<34}{'wall s':>9}{'cpu s':>9}{'x baseline':>12}{'of 4 s':>9}")
    print(f"{'comparison with cycles (baseline)':<34}{base_wall:>9.2f}{base_cpu:>9.2f}{1:>12.2f}")
    for test in ("hotellings2", "ttest2"):
        wall, cpu = _median(
            lambda test=test: spm_compare(  # type: ignore[misc]
                reference_stack, candidate_stack, recording.labels, test=test
            ),
            args.runs,
        )
        print(
            f"{'+ spm ' + test:<34}{wall:>9.2f}{cpu:>9.2f}{wall / base_wall:>12.2f}"
            f"{wall / TARGET_S:>9.0%}"
        )
    import spm1d

    def spm1d_alone() -> None:
        for m in range(MARKERS):
            a, b = reference_stack[:, :, m], candidate_stack[:, :, m]
            spm1d.stats.hotellings2(a, b).inference(0.05)

    wall, cpu = _median(spm1d_alone, args.runs)
    print(
        f"{'  spm1d T2 called as documented':<34}{wall:>9.2f}{cpu:>9.2f}"
        f"{wall / base_wall:>12.2f}{wall / TARGET_S:>9.0%}"
    )
    found = spm_compare(reference_stack, candidate_stack, recording.labels)
    clustered = sum(1 for m in found.markers if m.inference is not None and m.inference.clusters)
    print(f"(T2: {clustered} of {MARKERS} markers with clusters)")
    _breakdown(reference_stack, candidate_stack)
    _whole_comparisons(recording, candidate, args.runs)


if __name__ == "__main__":
    main()
