"""How long the aligned comparisons take: DTW and cycle analysis, against the 1 s target.

    python benchmarks/bench_analysis.py [--runs 5]

A pair of 3000-frame x 50-marker rowing recordings (100 Hz, 14 strokes: the
synthetic rower's 14 markers, each with two or three rigidly attached
neighbours to make 50, as marker clusters come; the candidate another rower's
seed with noise, stroke-to-stroke variability and 5% gaps). Times ``analyse``
end to end, as the worker runs it, for: the paper's frame-by-frame comparison
(the baseline), ``lag``, ``dtw``, cycles from the handle marker, cycles from the
stored catch events, and cycles with rigid alignment. Prints the median of
``--runs`` runs of each, its ratio to the baseline and to the 1 s target.

Not part of the test suite: it asserts nothing about speed, it prints.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import Any

import numpy as np

from services.analysis.pipeline import analyse
from services.c3d.labels import match_keys
from services.c3d.recording import Recording
from services.indicators import warm_up
from services.options import parse_options
from services.synth.rowing import synth_rowing

MARKERS = 50
TARGET_S = 1.0
CASES: dict[str, dict[str, Any]] = {
    "frame by frame (baseline)": {},
    "lag": {"time": {"mode": "lag"}},
    "dtw": {"time": {"mode": "dtw"}},
    "cycles, handle marker": {"cycles": {"mode": "marker", "marker": "HANDLE"}},
    "cycles, catch events": {"cycles": {"mode": "events", "event_label": "Catch"}},
    "cycles + rigid": {
        "cycles": {"mode": "marker", "marker": "HANDLE"},
        "space": {"mode": "rigid"},
    },
}


def rower(seed: int, *, noise_mm: float, variability: float, gaps: float) -> Recording:
    synth = synth_rowing(
        strokes=14,
        rate_hz=100.0,
        noise_mm=noise_mm,
        variability=variability,
        gap_fraction=gaps,
        seed=seed,
    )
    base = synth.positions_mm
    rng = np.random.default_rng(99)  # the same cluster layout for both rowers
    columns, labels = [base], list(synth.labels)
    k = 0
    while len(labels) < MARKERS:
        source = k % base.shape[1]
        columns.append(base[:, source : source + 1] + rng.normal(0.0, 40.0, 3))
        labels.append(f"{synth.labels[source]}_{k // base.shape[1] + 1}")
        k += 1
    positions = np.concatenate(columns, axis=1)
    return Recording(
        positions_mm=positions,
        labels=tuple(labels),
        match_keys=match_keys(labels),
        rate_hz=synth.rate_hz,
        first_frame=1,
        units="mm",
        events=synth.events,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()

    reference = rower(1, noise_mm=0.5, variability=0.0, gaps=0.0)
    candidate = rower(2, noise_mm=2.0, variability=0.05, gaps=0.05)
    print(
        f"reference {reference.frames} x {reference.markers}, "
        f"candidate {candidate.frames} x {candidate.markers} at {reference.rate_hz:g} Hz"
    )
    warm_up()
    baseline = None
    for name, raw in CASES.items():
        options = parse_options(raw)
        analyse(reference, candidate, options)  # first run: imports, caches
        times = []
        for _ in range(args.runs):
            started = time.perf_counter()
            result = analyse(reference, candidate, options)
            times.append(time.perf_counter() - started)
        median = statistics.median(times)
        baseline = baseline or median
        r = result.indicators.pearson or math.nan
        cycles = result.cycles
        extra = ""
        if cycles:
            mean_r = cycles.summary.pearson.mean or math.nan
            extra = f", cycles {cycles.reference.count}/{cycles.candidate.count}"
            extra += f", mean per-cycle r {mean_r:.4f}"
        print(
            f"{name:<28} median {median * 1000:8.1f} ms  x{median / baseline:6.1f} baseline  "
            f"{median / TARGET_S:5.2f} of 1 s  (r {r:.4f}{extra})"
        )


if __name__ == "__main__":
    main()
