"""How fast is ``compare``, against the 2 ms target and the paper's loops in plain Python.

    python benchmarks/bench_indicators.py [--runs 2000]

Builds a pair of 3000-frame x 50-marker recordings with ~5% of samples missing
(occlusions of 5 to 30 frames, as gaps come in real captures; a line with
independent single-frame gaps, the branch predictor's worst case, follows),
warms the JIT, and times, each as the median of many ``perf_counter`` runs:
``compare()``, ``compare().to_dict()``, and the compiled kernel alone, then
the kernel's numpy engine alone (a one-off command's, the same bits; its
ratio to the compiled one), with a check that the two agree bit for bit. Then the
paper's two C# loops (one for MSE, one for r), transliterated to plain Python
with the same skip of missing samples, a few runs, and checks that both give
the same numbers to 1e-9. Also times JIT compilation in fresh processes, with
an empty and with a filled cache.

Not part of the test suite: it asserts nothing about speed, it prints.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

from services.c3d.recording import FileInfo, Recording
from services.indicators import compare, warm_up
from services.indicators.kernel import kernel_input, marker_sums, use_engine
from services.indicators.matching import pair_markers

FRAMES, MARKERS = 3000, 50
GAP_SHARE = 0.05
TARGET_MS = 2.0
AGREEMENT = 1e-9


def _recording(positions_mm: np.ndarray, labels: list[str]) -> Recording:
    return Recording(
        positions_mm=positions_mm,
        labels=tuple(labels),
        match_keys=tuple(label.casefold() for label in labels),
        rate_hz=100.0,
        first_frame=1,
        units="mm",
        info=FileInfo(processor="intel", storage="float"),
    )


def _with_gaps(positions_mm: np.ndarray, rng: np.random.Generator, runs: bool) -> np.ndarray:
    out = positions_mm.copy()
    frames, markers, _ = out.shape
    if not runs:
        out[rng.random((frames, markers)) < GAP_SHARE] = np.nan
        return out
    missing = np.zeros((frames, markers), dtype=bool)
    while missing.mean() < GAP_SHARE:
        start, length = rng.integers(frames), rng.integers(5, 31)
        missing[start : start + length, rng.integers(markers)] = True
    out[missing] = np.nan
    return out


def make_pair(seed: int, runs: bool = True) -> tuple[Recording, Recording]:
    """A reference and a noisy, re-ordered candidate of the same smooth movement."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 30.0, FRAMES)[:, None, None]
    centre = rng.uniform(-1000.0, 1000.0, (1, MARKERS, 3))
    amplitude = rng.uniform(10.0, 400.0, (1, MARKERS, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, (1, MARKERS, 3))
    x = centre + amplitude * np.sin(2.0 * np.pi * 0.4 * t + phase)
    y = x + rng.normal(0.0, 3.0, x.shape)
    labels = [f"M{j:02d}" for j in range(MARKERS)]
    order = rng.permutation(MARKERS)
    reference = _recording(_with_gaps(x, rng, runs), labels)
    candidate = _recording(
        np.ascontiguousarray(_with_gaps(y, rng, runs)[:, order]), [labels[j] for j in order]
    )
    return reference, candidate


def paper_loops(reference: Recording, candidate: Recording) -> tuple[float, float]:
    """The paper's Example 1 (MSE) and Example 2 (Pearson r), in plain Python.

    As printed, plus what the definitions need: markers paired by match key,
    and a (frame, point) skipped unless its six coordinates are finite. The
    paper divides each term by the frame count as it adds it; with gaps that
    count is per point and known only after the loop, so the sums are divided
    at the end.
    """
    file1 = reference.positions_mm.tolist()
    file2 = candidate.positions_mm.tolist()
    column = {key: j for j, key in enumerate(candidate.match_keys)}
    points = [(i, column[k]) for i, k in enumerate(reference.match_keys) if k in column]
    frames = min(len(file1), len(file2))
    isfinite = math.isfinite

    def counted(p1: list[float], p2: list[float]) -> bool:
        return (
            isfinite(p1[0])
            and isfinite(p1[1])
            and isfinite(p1[2])
            and isfinite(p2[0])
            and isfinite(p2[1])
            and isfinite(p2[2])
        )

    # Example 1: mean squared error.
    wskaznik = 0.0
    samples = 0
    for i in range(frames):
        frame1, frame2 = file1[i], file2[i]
        for j, k in points:
            p1, p2 = frame1[j], frame2[k]
            if not counted(p1, p2):
                continue
            wskaznik += (p1[0] - p2[0]) * (p1[0] - p2[0])
            wskaznik += (p1[1] - p2[1]) * (p1[1] - p2[1])
            wskaznik += (p1[2] - p2[2]) * (p1[2] - p2[2])
            samples += 1
    mse = wskaznik / (samples * 3)

    # Example 2: Pearson r, means per point and axis first, then the sums.
    n = len(points)
    liczba = [0] * n
    x1sr, y1sr, z1sr = [0.0] * n, [0.0] * n, [0.0] * n
    x2sr, y2sr, z2sr = [0.0] * n, [0.0] * n, [0.0] * n
    for i in range(frames):
        frame1, frame2 = file1[i], file2[i]
        for p, (j, k) in enumerate(points):
            p1, p2 = frame1[j], frame2[k]
            if not counted(p1, p2):
                continue
            liczba[p] += 1
            x1sr[p] += p1[0]
            y1sr[p] += p1[1]
            z1sr[p] += p1[2]
            x2sr[p] += p2[0]
            y2sr[p] += p2[1]
            z2sr[p] += p2[2]
    for p in range(n):
        if liczba[p]:
            x1sr[p] /= liczba[p]
            y1sr[p] /= liczba[p]
            z1sr[p] /= liczba[p]
            x2sr[p] /= liczba[p]
            y2sr[p] /= liczba[p]
            z2sr[p] /= liczba[p]
    suma = suma1kwadrat = suma2kwadrat = 0.0
    for i in range(frames):
        frame1, frame2 = file1[i], file2[i]
        for p, (j, k) in enumerate(points):
            p1, p2 = frame1[j], frame2[k]
            if not counted(p1, p2):
                continue
            suma += (
                (p1[0] - x1sr[p]) * (p2[0] - x2sr[p])
                + (p1[1] - y1sr[p]) * (p2[1] - y2sr[p])
                + (p1[2] - z1sr[p]) * (p2[2] - z2sr[p])
            )
            suma1kwadrat += (p1[0] - x1sr[p]) ** 2 + (p1[1] - y1sr[p]) ** 2 + (p1[2] - z1sr[p]) ** 2
            suma2kwadrat += (p2[0] - x2sr[p]) ** 2 + (p2[1] - y2sr[p]) ** 2 + (p2[2] - z2sr[p]) ** 2
    return mse, suma / math.sqrt(suma1kwadrat * suma2kwadrat)


def timed(fn: Callable[[], object], runs: int) -> list[float]:
    """Seconds per call, ``runs`` calls after one untimed."""
    fn()
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        fn()
        times.append(time.perf_counter() - started)
    return times


def describe(name: str, times: list[float]) -> str:
    ms = sorted(t * 1e3 for t in times)
    p10, p90 = ms[len(ms) // 10], ms[(9 * len(ms)) // 10]
    return (
        f"{name:<30} median {statistics.median(ms):9.3f} ms   "
        f"(p10 {p10:.3f}, p90 {p90:.3f}; {len(ms)} runs)"
    )


_JIT_PROBE = (
    "import time; t = time.perf_counter(); import services.indicators as s; "
    "i = time.perf_counter() - t; print(i, s.warm_up())"
)


def jit_times() -> tuple[float, float]:
    """Seconds for ``warm_up()`` in a fresh process: with an empty cache, then with it filled."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        found = []
        for _ in range(2):
            out = subprocess.run(
                [sys.executable, "-c", _JIT_PROBE], env=env, check=True, capture_output=True
            )
            found.append(float(out.stdout.split()[1]))
        return found[0], found[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=2000, help="timed runs of compare()")
    parser.add_argument("--plain-runs", type=int, default=3, help="timed runs of the plain loops")
    args = parser.parse_args()

    warmed = warm_up()
    cold, cached = jit_times()
    reference, candidate = make_pair(seed=1)
    missing = np.isnan(reference.positions_mm[..., 0]).mean()
    print(
        f"{FRAMES} frames x {MARKERS} markers, {missing:.1%} of samples missing per recording "
        "(occlusions of 5-30 frames), candidate columns shuffled"
    )
    print(f"JIT warm-up in this process: {warmed:.3f} s")
    print(f"JIT in a fresh process: {cold:.2f} s with an empty cache, {cached:.3f} s from cache")
    print()

    pairs = pair_markers(reference, candidate)
    x, y = kernel_input(reference.positions_mm), kernel_input(candidate.positions_mm)
    columns = (pairs.reference_columns, pairs.candidate_columns)
    t_compare = timed(lambda: compare(reference, candidate), args.runs)
    t_dict = timed(lambda: compare(reference, candidate).to_dict(), args.runs)
    t_kernel = timed(lambda: marker_sums(x, y, *columns, FRAMES), args.runs)
    compiled = marker_sums(x, y, *columns, FRAMES)
    use_engine("numpy")
    t_numpy = timed(lambda: marker_sums(x, y, *columns, FRAMES), max(args.runs // 10, 5))
    vectorised = marker_sums(x, y, *columns, FRAMES)
    use_engine("numba")
    same_bits = all(
        np.ascontiguousarray(getattr(compiled, f)).tobytes()
        == np.ascontiguousarray(getattr(vectorised, f)).tobytes()
        for f in compiled.__dataclass_fields__
    )
    iid = make_pair(seed=1, runs=False)
    t_iid = timed(lambda: compare(*iid), args.runs)
    plain: list[tuple[float, float]] = []
    t_plain = timed(lambda: plain.append(paper_loops(reference, candidate)), args.plain_runs)

    print(describe("compare()", t_compare))
    print(describe("compare().to_dict()", t_dict))
    print(describe("kernel alone (marker_sums)", t_kernel))
    print(describe("kernel alone, numpy engine", t_numpy))
    print(
        f"numpy engine / compiled: {statistics.median(t_numpy) / statistics.median(t_kernel):.1f}x;"
        f" the same bits: {'yes' if same_bits else 'NO'}"
    )
    print(describe("compare(), independent gaps", t_iid))
    print(describe("plain Python, paper's loops", t_plain))
    median_compare = statistics.median(t_compare)
    ratio = statistics.median(t_plain) / median_compare
    print(f"plain Python / compare(): {ratio:,.0f}x")
    print()

    result = compare(reference, candidate)
    mse, r = plain[-1]
    assert result.mse_mm2 is not None and result.pearson is not None
    mse_diff = abs(result.mse_mm2 - mse) / abs(mse)
    r_diff = abs(result.pearson - r) / abs(r)
    agree = mse_diff <= AGREEMENT and r_diff <= AGREEMENT
    print(f"MSE {result.mse_mm2:.12g} mm^2 vs {mse:.12g}: relative difference {mse_diff:.1e}")
    print(f"r   {result.pearson:.15f} vs {r:.15f}: relative difference {r_diff:.1e}")
    print(f"agreement to {AGREEMENT:g}: {'yes' if agree else 'NO'}")
    met = median_compare * 1e3 <= TARGET_MS
    print(
        f"target: compare() median {median_compare * 1e3:.3f} ms <= {TARGET_MS:g} ms: "
        f"{'MET' if met else 'NOT MET'}"
    )
    return 0 if agree and same_bits else 1


if __name__ == "__main__":
    sys.exit(main())
