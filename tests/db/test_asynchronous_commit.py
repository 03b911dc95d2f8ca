"""Asynchronous commit for a comparison run's own writes, and for nothing else.

The worker's run connections say ``synchronous_commit`` off; its other
connections and the API's (an engine made as the API makes it, and the asyncio
read pool) say on, as does every connection with C3DSIM_RUN_ASYNCHRONOUS_COMMIT off.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from sqlalchemy import Engine, text

from devstack.servers import PostgresHandle
from services.db.async_pool import AsyncReadPool
from services.db.session import make_engine
from tests.e2e.stack import REPO

pytestmark = pytest.mark.timeout(120)


def _show(engine: Engine, name: str = "synchronous_commit") -> str:
    with engine.connect() as connection:
        return str(connection.execute(text(f"SHOW {name}")).scalar_one())


def test_an_engine_commits_synchronously_unless_asked(postgres: PostgresHandle) -> None:
    plain = make_engine(postgres.url)
    asynchronous = make_engine(postgres.url, asynchronous_commit=True)
    try:
        assert _show(plain) == "on"
        assert _show(asynchronous) == "off"
    finally:
        plain.dispose()
        asynchronous.dispose()


def test_the_setting_joins_the_server_options_the_url_or_pgoptions_give(
    postgres: PostgresHandle, monkeypatch: pytest.MonkeyPatch
) -> None:
    separator = "&" if "?" in postgres.url else "?"
    in_url = make_engine(
        f"{postgres.url}{separator}options=-c%20statement_timeout%3D4321",
        asynchronous_commit=True,
    )
    monkeypatch.setenv("PGOPTIONS", "-c lock_timeout=1234")
    from_environment = make_engine(postgres.url, asynchronous_commit=True)
    try:
        assert (_show(in_url), _show(in_url, "statement_timeout")) == ("off", "4321ms")
        assert (_show(from_environment), _show(from_environment, "lock_timeout")) == (
            "off",
            "1234ms",
        )
    finally:
        in_url.dispose()
        from_environment.dispose()


def test_the_api_read_pool_commits_synchronously(postgres: PostgresHandle) -> None:
    async def show() -> str:
        pool = AsyncReadPool(postgres.url, size=1, connect_timeout_s=5)
        try:
            async with pool.connection() as connection:
                cursor = await connection.execute("SHOW synchronous_commit")
                row = await cursor.fetchone()
                assert row is not None
                return str(row[0])
        finally:
            await pool.close()

    assert asyncio.run(show()) == "on"


# In a process of its own: worker.app reads the environment when imported.
# run_one is given a stand-in run_comparison that reports what the sessions it
# was handed say; the others are the factories batches and webhooks use.
_WORKER_SCRIPT = textwrap.dedent(
    """
    import json, uuid
    from sqlalchemy import text
    import worker.app as app
    import worker.comparisons as comparisons
    from services.comparison_runs import RunOutcome

    def show(factory):
        with factory() as session:
            return session.execute(text("SHOW synchronous_commit")).scalar_one()

    app._services = app.open_services(app.settings)
    seen = {}

    def run_comparison(*, session_factory, single_statements, **_):
        seen["run sessions"] = show(session_factory)
        seen["run statements"] = show(single_statements)
        return RunOutcome("succeeded")

    comparisons.run_comparison = run_comparison
    assert comparisons.run_one(uuid.uuid4(), announce=True) == "succeeded"
    seen["sessions"] = show(app._services.session_factory)
    print(json.dumps(seen))
    """
)


def _worker_says(postgres: PostgresHandle, tmp_path: Path, **env: str) -> dict[str, str]:
    environment = os.environ | {
        "DATABASE_URL": postgres.url,
        "REDIS_URL": "redis://127.0.0.1:9/0",  # never reached: announcing only logs a warning
        "C3DSIM_DATA_DIR": str(tmp_path / "data"),
        **env,
    }
    done = subprocess.run(
        [sys.executable, "-c", _WORKER_SCRIPT],
        cwd=REPO,
        env=environment,
        capture_output=True,
        text=True,
        timeout=100,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    said: dict[str, str] = json.loads(done.stdout.strip().splitlines()[-1])
    return said


def test_only_the_workers_run_sessions_commit_asynchronously(
    postgres: PostgresHandle, tmp_path: Path
) -> None:
    assert _worker_says(postgres, tmp_path) == {
        "run sessions": "off",
        "run statements": "off",
        "sessions": "on",
    }


def test_with_the_setting_off_every_worker_session_commits_synchronously(
    postgres: PostgresHandle, tmp_path: Path
) -> None:
    said = _worker_says(postgres, tmp_path, C3DSIM_RUN_ASYNCHRONOUS_COMMIT="false")
    assert set(said.values()) == {"on"} and len(said) == 3
