"""The service's CPU per comparison, this checkout against another, driven in alternation.

    python benchmarks/bench_service_ab.py OTHER_CHECKOUT [--rounds 10] [--batch 100]

Back-to-back runs of ``bench_service.py`` measure each checkout at another
moment, and on a shared machine the moment moves the numbers more than a
change does. Here both stacks run side by side (each as ``bench_service.py``
starts it: embedded PostgreSQL, redis-server, uvicorn, a Celery worker with 2
prefork children) and get ``--batch`` comparisons in turn (POST, then one
``GET`` with ``Prefer: wait=30``, 8 clients), ``--rounds`` times, the order
swapped every round; each stack's CPU (API, worker, PostgreSQL, Redis) is
summed over its own batches only. An idle stack costs next to nothing
meanwhile.

The other checkout's API and worker run with this interpreter, so with this
checkout's dependencies, on this checkout's migrations: for two commits with
the same lock and schema (a branch and the main it was made from).
Not part of the test suite: it asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import tempfile
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.bench_service import (
    SERVICE,
    HttpConnection,
    cpu_seconds,
    make_recordings,
    push,
    servers_of,
    upload,
)
from tests.e2e.client import make_key
from tests.e2e.stack import REPO, running_stack

CLIENTS = 8


@dataclass
class Side:
    name: str
    connections: list[HttpConnection]
    pairs: list[tuple[str, str]]
    roots: dict[str, int]
    cpu_s: dict[str, float] = field(default_factory=lambda: dict.fromkeys(SERVICE, 0.0))
    wall_s: float = 0.0
    comparisons: int = 0

    def fresh_connections(self) -> None:
        # uvicorn closes keep-alive connections idle for 5 s: the other side's turn.
        for connection in self.connections:
            connection.close()
            connection.reset()


async def bench(args: argparse.Namespace, base: Path, exits: ExitStack) -> list[Side]:
    paths = make_recordings(base, 6)
    sides = []
    for name, repo in (("this", REPO), ("other", Path(args.other).resolve())):
        stack = exits.enter_context(running_stack(base / name, repo=repo))
        key = make_key(stack.database_url, name="bench-ab")
        ids = upload(stack.url, key, paths)
        host, port = stack.url.removeprefix("http://").split(":")
        roots = {"api": stack.api.pid, "worker": stack.worker.pid}
        roots |= servers_of(base / name, stack.redis_url)
        connections = [HttpConnection(host, int(port), f"Bearer {key}") for _ in range(CLIENTS)]
        sides.append(
            Side(
                f"{name} ({repo})", connections, [(a, b) for a in ids for b in ids if a != b], roots
            )
        )
    for side in sides:  # warm-up: pools, prepared statements, the workers' first tasks
        side.fresh_connections()
        await push(side.connections, [side.pairs[i % len(side.pairs)] for i in range(64)], 0.0)
    for round_ in range(args.rounds):
        for side in sides if round_ % 2 == 0 else sides[::-1]:
            side.fresh_connections()
            workload = [side.pairs[i % len(side.pairs)] for i in range(args.batch)]
            before = cpu_seconds(side.roots)
            wall_s, _, _ = await push(side.connections, workload, 0.0)
            after = cpu_seconds(side.roots)
            for part in SERVICE:
                side.cpu_s[part] += after[part] - before[part]
            side.wall_s += wall_s
            side.comparisons += args.batch
    for side in sides:
        for connection in side.connections:
            connection.close()
    return sides


def report(sides: list[Side]) -> None:
    totals = {}
    for side in sides:
        per = {part: side.cpu_s[part] / side.comparisons * 1000.0 for part in SERVICE}
        totals[side.name] = per
        parts = ", ".join(f"{part} {per[part]:.2f}" for part in SERVICE)
        print(
            f"{side.name}: {side.comparisons} comparisons, "
            f"{side.comparisons / side.wall_s:.1f}/s; CPU per comparison: "
            f"service {sum(per.values()):.2f} ms ({parts})"
        )
    this, other = (totals[side.name] for side in sides)
    ratios = ", ".join(f"{part} {this[part] / other[part]:.2f}" for part in SERVICE)
    print(f"this / other: service {sum(this.values()) / sum(other.values()):.2f} ({ratios})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("other", help="the other checkout (same dependencies and schema)")
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--batch", type=int, default=100)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="c3dsim-bench-ab-") as base, ExitStack() as exits:
        sides = asyncio.run(bench(args, Path(base), exits))
    report(sides)


if __name__ == "__main__":
    main()
