"""Comparisons per second through the whole service, what they cost, and the time to a result.

    python benchmarks/bench_service.py [--comparisons 500] [--clients 8] [--poll-ms 20]

Starts the real stack the end-to-end tests use (embedded PostgreSQL,
redis-server, uvicorn, a Celery worker with 2 prefork children) in a temp
directory, uploads a few synthetic 600-frame x 50-marker recordings (written
as real C3D files), then pushes ``--comparisons`` comparisons of stored
recordings through the API from ``--clients`` concurrent clients, twice:

1. as the README recommends: each client POSTs one comparison, then one
   ``GET`` with ``Prefer: wait=30`` answers once it has succeeded;
2. polling: a ``GET`` every ``--poll-ms`` until it has succeeded.

The clients speak HTTP/1.1 over raw keep-alive sockets (one per client), so
the benchmark's own cost stays small beside what it measures: it is printed
("client", ms of CPU per comparison).

Reports, for each variant: comparisons per second (all comparisons / wall
time from the first POST to the last success); p50 / p95 from POST to the
client seeing ``succeeded`` and, from the rows' timestamps, from the row's
creation to the worker's commit of the result; the CPU each part of the
service spent per comparison (API, worker with its children, PostgreSQL,
Redis) and their sum; and the floor: ``analyse`` alone on one pair (what
the worker computes, in process), with the ratio of the service's CPU to it.
Whether the targets (>= 60 comparisons/s, p50 <= 120 ms with ``Prefer:
wait``; client <= 2 ms per comparison) were met is printed last. Everything
(the client too) shares this machine's cores.

Not part of the test suite: it asserts nothing, it prints. It runs against
any checkout with the same layout (``tests/e2e/stack.py``): copy it there to
measure an older commit in the same session.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import sys
import tempfile
import time
import uuid
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
import orjson

# The stack helper lives with the end-to-end tests, which are not an installed package.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from services.analysis.pipeline import analyse
from services.c3d import read_c3d
from services.c3d.write import write_c3d
from services.indicators import warm_up
from services.options import parse_options
from tests.e2e.client import make_key
from tests.e2e.stack import running_stack

FRAMES, MARKERS, RATE_HZ = 600, 50, 100.0
TARGET_PER_S = 60.0
TARGET_P50_MS = 120.0
TARGET_CLIENT_MS = 2.0
SERVICE = ("api", "worker", "postgres", "redis")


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


class HttpConnection:
    """One keep-alive HTTP/1.1 connection: a request at a time, bodies by Content-Length.

    Just what the benchmark sends and uvicorn answers (no chunked requests,
    no redirects, no TLS); a chunked answer is read too, for safety.
    """

    def __init__(self, host: str, port: int, authorization: str) -> None:
        self.host, self.port = host, port
        self._fixed = f"Host: {host}:{port}\r\nAuthorization: {authorization}\r\n".encode()
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def request(
        self, method: str, path: str, body: bytes | None = None, extra: bytes = b""
    ) -> tuple[int, dict[bytes, bytes], bytes]:
        if self._writer is None:
            self._reader, self._writer = await asyncio.open_connection(self.host, self.port)
        assert self._reader is not None
        head = f"{method} {path} HTTP/1.1\r\n".encode() + self._fixed + extra
        if body is not None:
            head += b"Content-Type: application/json\r\nContent-Length: %d\r\n" % len(body)
        self._writer.write(head + b"\r\n" + (body or b""))
        raw = await self._reader.readuntil(b"\r\n\r\n")
        lines = raw.split(b"\r\n")
        status = int(lines[0].split(b" ", 2)[1])
        headers = {}
        for line in lines[1:]:
            if line:
                name, _, value = line.partition(b":")
                headers[name.strip().lower()] = value.strip()
        if b"content-length" in headers:
            content = await self._reader.readexactly(int(headers[b"content-length"]))
        else:
            content = await self._chunked()
        return status, headers, content

    async def _chunked(self) -> bytes:
        assert self._reader is not None
        parts = []
        while True:
            size = int((await self._reader.readuntil(b"\r\n")).split(b";")[0], 16)
            parts.append(await self._reader.readexactly(size + 2))
            if size == 0:
                return b"".join(part[:-2] for part in parts)

    async def json(self, method: str, path: str, payload: Any = None, extra: bytes = b"") -> Any:
        body = None if payload is None else orjson.dumps(payload)
        status, _, content = await self.request(method, path, body, extra)
        if status >= 400:
            raise RuntimeError(f"{method} {path} answered {status}: {content[:500]!r}")
        return orjson.loads(content)

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()

    def reset(self) -> None:
        """Forget the connection (closed or not): the next request opens a new one."""
        self._reader = self._writer = None


@dataclass
class Variant:
    name: str
    wall_s: float
    seen_ms: list[float]
    service_ms: list[float]
    cpu_s: dict[str, float]


def multipart(path: Path) -> tuple[bytes, str]:
    """A multipart/form-data body holding the file as ``file``, and its Content-Type."""
    boundary = uuid.uuid4().hex
    body = (
        (
            f'--{boundary}\r\nContent-Disposition: form-data; name="file"; '
            f'filename="{path.name}"\r\nContent-Type: application/octet-stream\r\n\r\n'
        ).encode()
        + path.read_bytes()
        + f"\r\n--{boundary}--\r\n".encode()
    )
    return body, f"multipart/form-data; boundary={boundary}"


def upload(url: str, key: str, paths: list[Path]) -> list[str]:
    """Store the recordings (multipart, once: not measured) with the standard library."""
    import http.client

    host, port = url.removeprefix("http://").split(":")
    ids = []
    for path in paths:
        body, content_type = multipart(path)
        connection = http.client.HTTPConnection(host, int(port), timeout=60)
        connection.request(
            "POST",
            "/v1/recordings",
            body,
            {
                "Authorization": f"Bearer {key}",
                "Content-Type": content_type,
            },
        )
        response = connection.getresponse()
        content = response.read()
        if response.status >= 300:
            raise RuntimeError(f"upload answered {response.status}: {content[:500]!r}")
        ids.append(orjson.loads(content)["id"])
        connection.close()
    return ids


def baseline_analyse_ms(paths: list[Path], runs: int = 200) -> float:
    """``analyse`` alone with default options on one pair, in process (median ms of CPU).

    CPU time, not wall time: what the service's CPU per comparison is set
    against, and what a busy machine does not inflate.
    """
    reference, candidate = read_c3d(paths[0]), read_c3d(paths[1])
    warm_up()
    options = parse_options(None)
    analyse(reference, candidate, options)
    times = []
    for _ in range(runs):
        began = time.process_time()
        analyse(reference, candidate, options)
        times.append((time.process_time() - began) * 1000.0)
    return statistics.median(times)


async def baseline_round_trip_ms(connection: HttpConnection, runs: int = 300) -> float:
    times = []
    for _ in range(runs):
        began = time.perf_counter()
        await connection.request("GET", "/healthz")
        times.append((time.perf_counter() - began) * 1000.0)
    return statistics.median(times[runs // 10 :])


async def one_comparison(
    connection: HttpConnection, reference_id: str, candidate_id: str, poll_s: float
) -> tuple[float, float]:
    """(ms from POST to seeing succeeded, ms from the row's creation to its result)."""
    began = time.perf_counter()
    created = await connection.json(
        "POST", "/v1/comparisons", {"reference_id": reference_id, "candidate_id": candidate_id}
    )
    location = f"/v1/comparisons/{created['id']}"
    # poll_s == 0: one long-polling request (Prefer: wait) instead of a loop.
    extra = b"Prefer: wait=30\r\n" if poll_s == 0 else b""
    while True:
        if poll_s:
            await asyncio.sleep(poll_s)
        body = await connection.json("GET", location, extra=extra)
        if body["status"] == "succeeded":
            seen_ms = (time.perf_counter() - began) * 1000.0
            created_at = datetime.fromisoformat(body["created_at"])
            finished = datetime.fromisoformat(body["finished_at"])
            return seen_ms, (finished - created_at).total_seconds() * 1000.0
        if body["status"] == "failed":
            raise RuntimeError(f"comparison failed: {body['error']}")


async def push(
    connections: list[HttpConnection], pairs: list[tuple[str, str]], poll_s: float
) -> tuple[float, list[float], list[float]]:
    queue: asyncio.Queue[tuple[str, str]] = asyncio.Queue()
    for pair in pairs:
        queue.put_nowait(pair)
    seen: list[float] = []
    service: list[float] = []

    async def run_client(connection: HttpConnection) -> None:
        while not queue.empty():
            reference_id, candidate_id = queue.get_nowait()
            seen_ms, service_ms = await one_comparison(
                connection, reference_id, candidate_id, poll_s
            )
            seen.append(seen_ms)
            service.append(service_ms)

    began = time.perf_counter()
    await asyncio.gather(*(run_client(connection) for connection in connections))
    return time.perf_counter() - began, seen, service


async def measure(
    name: str,
    connections: list[HttpConnection],
    workload: list[tuple[str, str]],
    poll_s: float,
    roots: dict[str, int],
) -> Variant:
    # Warm-up: connection pools, the workers' first tasks, prepared statements.
    await push(connections, workload[: len(connections) * 4], poll_s)
    before = cpu_seconds(roots)
    wall_s, seen, service = await push(connections, workload, poll_s)
    used = {part: t - before[part] for part, t in cpu_seconds(roots).items()}
    return Variant(name, wall_s, seen, service, used)


async def bench(args: argparse.Namespace, base: Path) -> None:
    paths = make_recordings(base, args.recordings)
    analyse_ms = baseline_analyse_ms(paths)
    env = {"C3DSIM_LOG_LEVEL": args.log_level}
    with running_stack(base / "stack", worker_concurrency=args.workers, env=env) as stack:
        key = make_key(stack.database_url, name="bench")
        ids = upload(stack.url, key, paths)
        host, port = stack.url.removeprefix("http://").split(":")
        connections = [
            HttpConnection(host, int(port), f"Bearer {key}") for _ in range(args.clients)
        ]
        try:
            round_trip_ms = await baseline_round_trip_ms(connections[0])
            pairs = [(a, b) for a in ids for b in ids if a != b]
            workload = [pairs[i % len(pairs)] for i in range(args.comparisons)]
            roots = {"api": stack.api.pid, "worker": stack.worker.pid}
            roots |= servers_of(base / "stack", stack.redis_url)
            variants = [await measure("Prefer: wait=30", connections, workload, 0.0, roots)]
            if args.poll_ms:
                variants.append(
                    await measure(
                        f"polling every {args.poll_ms:g} ms",
                        connections,
                        workload,
                        args.poll_ms / 1000.0,
                        roots,
                    )
                )
        finally:
            for connection in connections:
                connection.close()
    report(args, variants, analyse_ms, round_trip_ms)


def report(
    args: argparse.Namespace, variants: list[Variant], analyse_ms: float, round_trip_ms: float
) -> None:
    print(
        f"stack        uvicorn (1 process), Celery prefork x{args.workers}, {os.cpu_count()} cores"
    )
    print(
        f"workload     {args.comparisons} comparisons of {FRAMES} frames x {MARKERS} markers, "
        f"{args.clients} clients (raw keep-alive HTTP/1.1), per variant"
    )
    print(f"floor        analyse() alone: {analyse_ms:.2f} ms of CPU (median, in process)")
    print(f"baseline     empty HTTP round trip (GET /healthz): {round_trip_ms:.2f} ms (median)")
    for variant in variants:
        n = len(variant.seen_ms)
        rate = n / variant.wall_s
        p50, p95 = percentile(variant.seen_ms, 50), percentile(variant.seen_ms, 95)
        per = {part: t / n * 1000.0 for part, t in variant.cpu_s.items()}
        service_ms = sum(per[part] for part in SERVICE if part in per)
        print(f"-- {variant.name}")
        print(f"throughput   {rate:.1f} comparisons/s ({variant.wall_s:.2f} s wall)")
        print(f"latency      POST -> seen succeeded: p50 {p50:.1f} ms, p95 {p95:.1f} ms")
        print(
            f"             row created -> result committed: "
            f"p50 {percentile(variant.service_ms, 50):.1f} ms, "
            f"p95 {percentile(variant.service_ms, 95):.1f} ms"
        )
        parts = ", ".join(f"{part} {per[part]:.2f}" for part in SERVICE if part in per)
        print(f"cpu          service {service_ms:.2f} ms per comparison ({parts})")
        print(
            f"             client {per['client']:.2f} ms per comparison; "
            f"service / analyse() floor: x{service_ms / analyse_ms:.1f} CPU, "
            f"p50 latency x{p50 / analyse_ms:.0f}"
        )
        others = per["machine"] - service_ms - per["client"]
        print(
            f"             the machine was {variant.cpu_s['machine'] / variant.wall_s * 100:.0f}% "
            f"busy (of {os.cpu_count()}00%); processes outside this benchmark: "
            f"{others * n / 1000.0 / variant.wall_s * 100:.0f}%"
        )
    first = variants[0]
    n = len(first.seen_ms)
    rate_ok = n / first.wall_s >= TARGET_PER_S
    p50_ok = percentile(first.seen_ms, 50) <= TARGET_P50_MS
    client_ok = first.cpu_s["client"] / n * 1000.0 <= TARGET_CLIENT_MS
    print(
        f"targets      with Prefer: wait: >= {TARGET_PER_S:g}/s {'met' if rate_ok else 'NOT met'}; "
        f"p50 <= {TARGET_P50_MS:g} ms {'met' if p50_ok else 'NOT met'}; "
        f"client <= {TARGET_CLIENT_MS:g} ms {'met' if client_ok else 'NOT met'}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--comparisons", type=int, default=500)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument(
        "--poll-ms", type=float, default=20.0, help="the polling variant's interval; 0: skip it"
    )
    parser.add_argument("--workers", type=int, default=2, help="Celery prefork children")
    parser.add_argument("--recordings", type=int, default=6)
    parser.add_argument("--log-level", default="INFO", help="the API's and worker's")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="c3dsim-bench-") as base:
        asyncio.run(bench(args, Path(base)))


if __name__ == "__main__":
    main()
