"""The SQL one comparison costs through the service: each statement, its calls and its time.

    python benchmarks/bench_statements.py [--comparisons 300] [--clients 8]

Starts the stack ``benchmarks/bench_service.py`` measures (embedded
PostgreSQL, redis-server, uvicorn, a Celery worker with 2 prefork children),
turns on PostgreSQL's ``pg_stat_statements`` (the embedded server ships it;
it needs a restart, which the API and the worker ride out as they would a
real one), pushes ``--comparisons`` comparisons of stored recordings the way
the README recommends (a POST, then one ``GET`` with ``Prefer: wait=30``),
and prints every statement PostgreSQL ran meanwhile: calls and execution plus
planning time per comparison, and the CPU the API's and the worker's
backends used per comparison (from /proc).

BEGIN and COMMIT are statements too (``track_utility``): a transaction
around one statement is two more round trips, and shows here.

``--setting NAME=VALUE`` and ``--sql STATEMENT`` measure a what-if the same
way (``--setting synchronous_commit=off``; ``--sql "ALTER TABLE ..."``).

Not part of the test suite: it asserts nothing, it prints. Like
``bench_service.py`` it runs against any checkout with the same layout:
copy it there to count an older commit's statements.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import psycopg

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.bench_service import (
    HttpConnection,
    cpu_seconds,
    make_recordings,
    push,
    servers_of,
    upload,
)
from tests.e2e.client import make_key
from tests.e2e.stack import running_stack

_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_s(pid: int) -> float:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return 0.0
    fields = stat[stat.rindex(")") + 2 :].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def _socket_owners() -> dict[int, int]:
    """Unix socket inode -> the pid holding it, from /proc."""
    owners = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            fds = os.listdir(f"/proc/{entry}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(f"/proc/{entry}/fd/{fd}")
            except OSError:
                continue
            if target.startswith("socket:["):
                owners[int(target[8:-1])] = int(entry)
    return owners


def _parents() -> dict[int, int]:
    out = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            out[int(entry)] = int(stat[stat.rindex(")") + 2 :].split()[1])
    return out


def backends(conninfo: str, sides: dict[str, int]) -> dict[int, str]:
    """PostgreSQL's client backends by pid, each named by the process it serves.

    The peer of each backend's Unix socket (``ss``) is a socket of the API,
    of a worker process (the worker's tree), or of something else.
    """
    with psycopg.connect(conninfo, autocommit=True) as connection:
        pids = {
            pid
            for (pid,) in connection.execute(
                "SELECT pid FROM pg_stat_activity "
                "WHERE backend_type = 'client backend' AND pid <> pg_backend_pid()"
            ).fetchall()
        }
    owners = _socket_owners()
    parents = _parents()
    listing = subprocess.run(["ss", "-xn"], capture_output=True, text=True, check=True).stdout
    named = {}
    for line in listing.splitlines():
        fields = line.split()
        if len(fields) < 8 or not fields[5].isdigit() or not fields[7].isdigit():
            continue
        mine, peer = int(fields[5]), int(fields[7])
        backend = owners.get(mine)
        if backend is None or backend not in pids:
            continue
        client = owners.get(peer)
        side = "other"
        while client is not None and client > 1:
            found = [name for name, root in sides.items() if root == client]
            if found:
                side = found[0]
                break
            client = parents.get(client)
        named[backend] = side
    return named


def _short(query: str, width: int) -> str:
    text = re.sub(r"\s+", " ", query).strip()
    return text if len(text) <= width else text[: width - 3] + "..."


async def _run(args: argparse.Namespace, base: Path) -> None:
    paths = make_recordings(base, args.recordings)
    with running_stack(base / "stack", worker_concurrency=args.workers) as stack:
        conninfo = stack.database_url
        with psycopg.connect(conninfo, autocommit=True) as connection:
            connection.execute("ALTER SYSTEM SET shared_preload_libraries = 'pg_stat_statements'")
            connection.execute("ALTER SYSTEM SET pg_stat_statements.track_planning = on")
            connection.execute("ALTER SYSTEM SET pg_stat_statements.track_utility = on")
            # What-ifs, measured the same way: a server setting, a change of the schema.
            for setting in args.setting:
                name, _, value = setting.partition("=")
                connection.execute(f"ALTER SYSTEM SET {name} = '{value}'")
            for statement in args.sql:
                connection.execute(statement)
        stack.stop_postgres()
        stack.start_postgres()
        with psycopg.connect(conninfo, autocommit=True) as connection:
            connection.execute("CREATE EXTENSION IF NOT EXISTS pg_stat_statements")
        key = make_key(conninfo, name="statements")
        ids = upload(stack.url, key, paths)
        host, port = stack.url.removeprefix("http://").split(":")
        connections = [
            HttpConnection(host, int(port), f"Bearer {key}") for _ in range(args.clients)
        ]
        try:
            pairs = [(a, b) for a in ids for b in ids if a != b]
            workload = [pairs[i % len(pairs)] for i in range(args.comparisons)]
            # Warm-up: pools refilled after the restart, statements prepared.
            await push(connections, workload[: args.clients * 8], 0.0)
            with psycopg.connect(conninfo, autocommit=True) as connection:
                connection.execute("SELECT pg_stat_statements_reset()")
            sides = {"api": stack.api.pid, "worker": stack.worker.pid}
            named = backends(conninfo, sides)
            before = {pid: _cpu_s(pid) for pid in named}
            roots = {"postgres": servers_of(base / "stack", stack.redis_url)["postgres"]}
            server_before = cpu_seconds(roots)["postgres"]
            await push(connections, workload, 0.0)
            server_s = cpu_seconds(roots)["postgres"] - server_before
            # A backend opened during the run counts from its start.
            cpu: dict[str, float] = {}
            for pid, side in backends(conninfo, sides).items():
                used = _cpu_s(pid) - before.get(pid, 0.0)
                cpu[side] = cpu.get(side, 0.0) + used
            with psycopg.connect(conninfo, autocommit=True) as connection:
                rows = connection.execute(
                    "SELECT query, calls, total_exec_time, total_plan_time, rows "
                    "FROM pg_stat_statements "
                    "WHERE query NOT ILIKE '%pg_stat_statements%' "
                    "AND query NOT ILIKE '%pg_stat_activity%' "
                    "ORDER BY total_exec_time + total_plan_time DESC"
                ).fetchall()
        finally:
            for http in connections:
                http.close()
    n = args.comparisons
    print(f"{n} comparisons (POST + GET Prefer: wait=30), {args.clients} clients")
    print(f"{'calls/cmp':>9} {'exec ms':>8} {'plan ms':>8}  statement (per comparison)")
    total_calls = total_ms = 0.0
    for query, calls, exec_ms, plan_ms, _ in rows:
        per_calls = calls / n
        if per_calls < 0.005:
            continue
        total_calls += per_calls
        total_ms += (exec_ms + plan_ms) / n
        print(
            f"{per_calls:9.3f} {exec_ms / n:8.4f} {plan_ms / n:8.4f}  {_short(query, args.width)}"
        )
    print(f"{total_calls:9.3f} {total_ms:8.4f}           all statements (exec + plan)")
    per_side = ", ".join(f"{side} {used / n * 1000.0:.2f}" for side, used in sorted(cpu.items()))
    print(f"backend CPU ms per comparison: {per_side}")
    print(f"PostgreSQL's every process: {server_s / n * 1000.0:.2f} ms of CPU per comparison")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--comparisons", type=int, default=300)
    parser.add_argument("--clients", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--recordings", type=int, default=6)
    parser.add_argument("--width", type=int, default=150)
    parser.add_argument(
        "--setting", action="append", default=[], help="NAME=VALUE, set for the run (a what-if)"
    )
    parser.add_argument(
        "--sql", action="append", default=[], help="a statement run first (a what-if)"
    )
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="c3dsim-statements-") as base:
        asyncio.run(_run(args, Path(base)))


if __name__ == "__main__":
    main()
