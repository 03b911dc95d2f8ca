"""Comparisons per second through the whole service, and the time from POST to succeeded.

    python benchmarks/bench_service.py [--comparisons 500] [--clients 8] [--poll-ms 20]

Starts the real stack the end-to-end tests use (embedded PostgreSQL,
redis-server, uvicorn, a Celery worker with 2 prefork children) in a temp
directory, uploads a few synthetic 600-frame x 50-marker recordings (written
as real C3D files), then pushes ``--comparisons`` comparisons of stored
recordings through the API from ``--clients`` concurrent clients. Each client
POSTs one comparison, polls it every ``--poll-ms`` until it has succeeded, then
starts the next.

Reports, in the same run:

* baselines: ``compare()`` alone on one pair, and an empty HTTP round trip
  (``GET /healthz``) from the same client;
* comparisons per second (all comparisons / wall time from the first POST to
  the last success);
* p50 / p95 from POST to the client seeing ``succeeded`` (includes the polling
  granularity) and, from the rows' timestamps, from the row's creation to the
  worker's commit of the result (the service alone);

and whether the targets (>= 50 comparisons/s, p50 <= 150 ms) were met.
Everything (the client too) shares this machine's cores.

Not part of the test suite: it asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

# The stack helper lives with the end-to-end tests, which are not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.c3d import read_c3d
from services.c3d.write import write_c3d
from services.indicators import compare, warm_up
from tests.e2e.client import bearer, make_key
from tests.e2e.stack import running_stack

FRAMES, MARKERS, RATE_HZ = 600, 50, 100.0
TARGET_PER_S = 50.0
TARGET_P50_MS = 150.0


def synthetic_positions(seed: int) -> np.ndarray:
    """Smooth trajectories, (frames, markers, 3) in mm, with a few occlusions."""
    rng = np.random.default_rng(seed)
    t = np.arange(FRAMES) / RATE_HZ
    base = rng.uniform(-800.0, 800.0, size=(1, MARKERS, 3))
    amplitude = rng.uniform(20.0, 200.0, size=(1, MARKERS, 3))
    phase = rng.uniform(0.0, 2 * np.pi, size=(1, MARKERS, 3))
    frequency = rng.uniform(0.5, 1.5)
    positions = base + amplitude * np.sin(2 * np.pi * frequency * t[:, None, None] + phase)
    positions += rng.normal(0.0, 1.0, size=positions.shape)
    for _ in range(10):
        marker = int(rng.integers(MARKERS))
        start = int(rng.integers(FRAMES - 30))
        positions[start : start + int(rng.integers(5, 30)), marker, :] = np.nan
    return positions


def _processes() -> dict[int, tuple[int, float, str]]:
    """pid -> (parent pid, CPU seconds used, command line), from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            command = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat[stat.rindex(")") + 2 :].split()
        out[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick, command)
    return out


def servers_of(base: Path, redis_url: str) -> dict[str, int]:
    """The pids of the PostgreSQL postmaster (data under ``base``) and of redis-server."""
    redis_address = redis_url.removeprefix("redis://").split("/")[0]
    found = {}
    for pid, (_, _, command) in _processes().items():
        if "postgres" in command and f"-D {base}" in command:
            found["postgres"] = pid
        elif "redis-server" in command and redis_address in command:
            found["redis"] = pid
    return found


def cpu_seconds(roots: dict[str, int]) -> dict[str, float]:
    """CPU time of each root with its descendants, of this process, and of the machine."""
    processes = _processes()
    children: dict[int, list[int]] = {}
    for pid, (parent, _, _) in processes.items():
        children.setdefault(parent, []).append(pid)

    def tree(pid: int) -> float:
        own = processes[pid][1] if pid in processes else 0.0
        return own + sum(tree(child) for child in children.get(pid, []))

    used = {name: tree(pid) for name, pid in roots.items()}
    times = os.times()
    used["client"] = times.user + times.system
    busy = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    # user nice system idle iowait irq softirq steal: everything but idle and iowait
    used["machine"] = (sum(map(int, busy[:8])) - int(busy[3]) - int(busy[4])) / os.sysconf(
        "SC_CLK_TCK"
    )
    return used


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def make_recordings(directory: Path, count: int) -> list[Path]:
    labels = [f"M{i:02d}" for i in range(MARKERS)]
    paths = []
    for seed in range(count):
        path = directory / f"synthetic-{seed}.c3d"
        write_c3d(path, synthetic_positions(seed), labels, RATE_HZ)
        paths.append(path)
    return paths


def baseline_compare_ms(paths: list[Path], runs: int = 200) -> float:
    reference, candidate = read_c3d(paths[0]), read_c3d(paths[1])
    warm_up()
    compare(reference, candidate)
    times = []
    for _ in range(runs):
        began = time.perf_counter()
        compare(reference, candidate).to_dict()
        times.append((time.perf_counter() - began) * 1000.0)
    return statistics.median(times)


async def baseline_round_trip_ms(client: httpx.AsyncClient, runs: int = 300) -> float:
    times = []
    for _ in range(runs):
        began = time.perf_counter()
        response = await client.get("/healthz")
        response.raise_for_status()
        times.append((time.perf_counter() - began) * 1000.0)
    return statistics.median(times[runs // 10 :])


async def one_comparison(
    client: httpx.AsyncClient, reference_id: str, candidate_id: str, poll_s: float
) -> tuple[float, float]:
    """(ms from POST to seeing succeeded, ms from the row's creation to its result)."""
    began = time.perf_counter()
    response = await client.post(
        "/v1/comparisons", json={"reference_id": reference_id, "candidate_id": candidate_id}
    )
    if response.status_code != 202:
        raise RuntimeError(f"POST answered {response.status_code}: {response.text}")
    location = response.headers["location"]
    # poll_s == 0: one long-polling request (Prefer: wait) instead of a loop.
    headers = {"Prefer": "wait=30"} if poll_s == 0 else None
    while True:
        if poll_s:
            await asyncio.sleep(poll_s)
        body: dict[str, Any] = (await client.get(location, headers=headers)).json()
        if body["status"] == "succeeded":
            seen_ms = (time.perf_counter() - began) * 1000.0
            created = datetime.fromisoformat(body["created_at"])
            finished = datetime.fromisoformat(body["finished_at"])
            return seen_ms, (finished - created).total_seconds() * 1000.0
        if body["status"] == "failed":
            raise RuntimeError(f"comparison failed: {body['error']}")


async def push(
    client: httpx.AsyncClient, pairs: list[tuple[str, str]], clients: int, poll_s: float
) -> tuple[float, list[float], list[float]]:
    queue: asyncio.Queue[tuple[str, str]] = asyncio.Queue()
    for pair in pairs:
        queue.put_nowait(pair)
    seen: list[float] = []
    service: list[float] = []

    async def run_client() -> None:
        while not queue.empty():
            reference_id, candidate_id = queue.get_nowait()
            seen_ms, service_ms = await one_comparison(client, reference_id, candidate_id, poll_s)
            seen.append(seen_ms)
            service.append(service_ms)

    began = time.perf_counter()
    await asyncio.gather(*(run_client() for _ in range(clients)))
    return time.perf_counter() - began, seen, service


async def bench(args: argparse.Namespace, base: Path) -> None:
    paths = make_recordings(base, args.recordings)
    compare_ms = baseline_compare_ms(paths)
    env = {"C3DSIM_LOG_LEVEL": args.log_level}
    with running_stack(base / "stack", worker_concurrency=args.workers, env=env) as stack:
        limits = httpx.Limits(max_connections=args.clients * 2, max_keepalive_connections=64)
        headers = bearer(make_key(stack.database_url, name="bench"))
        async with httpx.AsyncClient(
            base_url=stack.url, timeout=60.0, limits=limits, headers=headers
        ) as client:
            ids = []
            for path in paths:
                with open(path, "rb") as file:
                    response = await client.post(
                        "/v1/recordings", files={"file": (path.name, file.read())}
                    )
                response.raise_for_status()
                ids.append(response.json()["id"])
            pairs = [(a, b) for a in ids for b in ids if a != b]
            round_trip_ms = await baseline_round_trip_ms(client)
            poll_s = args.poll_ms / 1000.0
            # Warm-up: connection pools, the workers' first tasks.
            await push(client, pairs[: args.clients * 2], args.clients, poll_s)
            workload = [pairs[i % len(pairs)] for i in range(args.comparisons)]
            roots = {"api": stack.api.pid, "worker": stack.worker.pid}
            roots |= servers_of(base / "stack", stack.redis_url)
            before = cpu_seconds(roots)
            wall_s, seen, service = await push(client, workload, args.clients, poll_s)
            used = {name: t - before[name] for name, t in cpu_seconds(roots).items()}

    rate = len(seen) / wall_s
    p50, p95 = percentile(seen, 50), percentile(seen, 95)
    print(
        f"stack        uvicorn (1 process), Celery prefork x{args.workers}, {os.cpu_count()} cores"
    )
    print(f"workload     {len(seen)} comparisons of {FRAMES} frames x {MARKERS} markers, "
          f"{args.clients} clients, " + (f"polling every {args.poll_ms:g} ms" if args.poll_ms
          else "each waiting with Prefer: wait=30"))  # fmt: skip
    print(f"baseline     compare() + to_dict(): {compare_ms:.2f} ms (median, in process)")
    print(f"baseline     empty HTTP round trip (GET /healthz): {round_trip_ms:.2f} ms (median)")
    print(f"throughput   {rate:.1f} comparisons/s ({wall_s:.2f} s wall)")
    print(f"latency      POST -> seen succeeded: p50 {p50:.1f} ms, p95 {p95:.1f} ms")
    print(
        f"             row created -> result committed: p50 {percentile(service, 50):.1f} ms, "
        f"p95 {percentile(service, 95):.1f} ms"
    )
    per = ", ".join(f"{name} {t / len(seen) * 1000:.1f}" for name, t in used.items())
    print(f"cpu          ms per comparison: {per}")
    others = used["machine"] - sum(t for name, t in used.items() if name != "machine")
    print(
        f"             the machine was {used['machine'] / wall_s * 100:.0f}% busy "
        f"(of {os.cpu_count()}00%); processes outside this benchmark: "
        f"{others / wall_s * 100:.0f}%"
    )
    rate_ok, p50_ok = rate >= TARGET_PER_S, p50 <= TARGET_P50_MS
    print(
        f"targets      >= {TARGET_PER_S:g}/s: {'met' if rate_ok else 'NOT met'}; "
        f"p50 <= {TARGET_P50_MS:g} ms: {'met' if p50_ok else 'NOT met'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--comparisons", type=int, default=500)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument(
        "--poll-ms", type=float, default=20.0, help="0: wait with Prefer: wait=30 instead"
    )
    parser.add_argument("--workers", type=int, default=2, help="Celery prefork children")
    parser.add_argument("--recordings", type=int, default=6)
    parser.add_argument("--log-level", default="INFO", help="the API's and worker's")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="c3dsim-bench-") as base:
        asyncio.run(bench(args, Path(base)))


if __name__ == "__main__":
    main()
