"""The API's own CPU per comparison request pair, in process, on real PostgreSQL and Redis.

    python benchmarks/bench_api_request.py [--pairs 2000] [--profile FILE]

Builds the app as ``api.main`` does (JSON logging to a file, the lifespan's
services), stores two small recordings, then calls the ASGI app directly (no
socket, no HTTP parsing: what uvicorn adds is not measured) with what
``benchmarks/bench_service.py``'s clients send: ``POST /v1/comparisons``,
then ``GET /v1/comparisons/{id}`` of it. No worker runs, so the GET reads a
queued comparison without ``Prefer: wait`` (one read of the row, as a
waited GET does once the announcement came).

Prints the CPU (``time.process_time``) of a block of pairs, in µs per pair,
the least and the median over ``--rounds`` blocks (other processes on the
machine inflate a block, never deflate it): the framework's and the endpoints' Python, the
statements' client side, the log lines. ``--profile`` writes a cProfile of
one more block (``python -m pstats FILE``). Not part of the test suite: it
asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import asyncio
import cProfile
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import orjson
import uvloop

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from api.app import create_app
from devstack.servers import start_postgres, start_redis
from services.c3d.write import write_c3d
from services.db.migrate import upgrade
from services.logs import configure_logging
from services.settings import Settings
from tests.e2e.client import make_key

from bench_service import multipart  # isort: skip (this folder, put on sys.path above)


class Call:
    """One ASGI request: the scope uvicorn would build, a body, the answer collected."""

    def __init__(self, app: Any, host: tuple[str, int]) -> None:
        self.app = app
        self.host = host

    async def __call__(
        self, method: str, path: str, headers: list[tuple[bytes, bytes]], body: bytes = b""
    ) -> tuple[int, bytes]:
        scope = {
            "type": "http",
            "asgi": {"version": "3.0", "spec_version": "2.4"},
            "http_version": "1.1",
            "server": ("127.0.0.1", 8000),
            "client": self.host,
            "scheme": "http",
            "method": method,
            "root_path": "",
            "path": path,
            "raw_path": path.encode(),
            "query_string": b"",
            "headers": [(b"host", b"127.0.0.1:8000"), *headers],
            "state": {},
        }
        sent = False
        status = 0
        chunks: list[bytes] = []

        async def receive() -> dict[str, Any]:
            nonlocal sent
            if sent:
                await asyncio.Event().wait()
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}

        async def send(message: dict[str, Any]) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            else:
                chunks.append(message.get("body", b""))

        await self.app(scope, receive, send)
        return status, b"".join(chunks)


async def run(args: argparse.Namespace, base: Path) -> None:
    postgres = start_postgres(base)
    redis = start_redis(base)
    try:
        upgrade(postgres.url)
        settings = Settings(database_url=postgres.url, redis_url=redis.url, data_dir=base / "data")
        # As api.main: every record through the JSON handler, to a file here.
        sys.stderr = open(base / "api.log", "w")  # noqa: SIM115 (the process's stderr)
        configure_logging(args.log_level)
        app = create_app(settings)
        key = make_key(postgres.url, name="bench")
        auth = [(b"authorization", f"Bearer {key}".encode())]
        call = Call(app, ("127.0.0.1", 50000))
        async with app.router.lifespan_context(app):
            ids = []
            for seed in range(2):
                path = base / f"r{seed}.c3d"
                t = np.arange(200) / 100.0
                positions = np.stack(
                    [np.sin(t + seed)[:, None] * np.ones((1, 5)) * k for k in (100, 200, 300)],
                    axis=-1,
                )
                write_c3d(path, positions, [f"M{i}" for i in range(5)], 100.0)
                body, content_type = multipart(path)
                status, answer = await call(
                    "POST",
                    "/v1/recordings",
                    [*auth, (b"content-type", content_type.encode())],
                    body,
                )
                assert status == 201, answer
                ids.append(orjson.loads(answer)["id"])
            payload = orjson.dumps({"reference_id": ids[0], "candidate_id": ids[1]})
            post_headers = [
                *auth,
                (b"content-type", b"application/json"),
                (b"content-length", str(len(payload)).encode()),
            ]

            async def pair() -> None:
                status, answer = await call("POST", "/v1/comparisons", post_headers, payload)
                assert status == 202, answer
                location = f"/v1/comparisons/{orjson.loads(answer)['id']}"
                status, answer = await call("GET", location, auth)
                assert status == 200, answer

            for _ in range(200):  # warm-up: pools, prepared statements, caches
                await pair()
            blocks = []
            for _ in range(args.rounds):
                began = time.process_time()
                for _ in range(args.pairs // args.rounds):
                    await pair()
                blocks.append((time.process_time() - began) / (args.pairs // args.rounds))
            if args.profile:
                profile = cProfile.Profile(time.thread_time)
                profile.enable()
                for _ in range(args.pairs // args.rounds):
                    await pair()
                profile.disable()
                profile.dump_stats(args.profile)
        sys.stderr = sys.__stderr__
        each = ", ".join(f"{block * 1e6:.0f}" for block in sorted(blocks))
        print(
            f"api in process: POST + GET of a comparison: min {min(blocks) * 1e6:.0f}, median "
            f"{statistics.median(blocks) * 1e6:.0f} us of CPU per pair ({args.rounds} blocks "
            f"of {args.pairs // args.rounds}: {each})"
        )
    finally:
        redis.stop()
        postgres.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--pairs", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--log-level", default="INFO")
    parser.add_argument("--profile", type=Path)
    args = parser.parse_args()
    logging.getLogger().setLevel(logging.INFO)
    # uvloop, as uvicorn picks it when it is installed.
    with (
        tempfile.TemporaryDirectory(prefix="bench-api-") as base,
        asyncio.Runner(loop_factory=uvloop.new_event_loop) as runner,
    ):
        runner.run(run(args, Path(base)))


if __name__ == "__main__":
    main()
