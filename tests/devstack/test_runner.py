"""The dev runner (``python -m devstack.run``, what ``make run`` runs) as a user meets it.

Each test starts the real runner on the embedded PostgreSQL and Redis in a
data directory of its own, with DATABASE_URL and REDIS_URL unset, and looks at
it from outside: its output, its exit code, the processes it leaves.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import psutil
import pytest

from devstack.guard import postmaster_pid
from devstack.servers import embedded_pgdata, free_port
from tests.conftest import REPO

# Liveness bounds, not speed claims: a loaded two-core machine starts the stack slowly.
START_TIMEOUT_S = 180.0
STOP_TIMEOUT_S = 60.0
# A killed runner's children get SIGTERM from the kernel: uvicorn drains for up
# to 10 s, Celery finishes (no) tasks, PostgreSQL shuts down fast.
ORPHAN_TIMEOUT_S = 30.0

pytestmark = pytest.mark.timeout(600)


@dataclass
class Runner:
    process: subprocess.Popen[bytes]
    data_dir: Path
    url: str
    log: Path

    @property
    def output(self) -> str:
        return self.log.read_text(errors="replace")

    def banner(self) -> str:
        text = self.output
        return text[text.index("c3dsim is serving on") :]

    def stack(self) -> list[psutil.Process]:
        """Every process of the stack: the runner's descendants and the postmaster's family."""
        processes = [psutil.Process(self.process.pid)]
        processes += processes[0].children(recursive=True)
        pid = postmaster_pid(embedded_pgdata(self.data_dir))
        assert pid is not None, "no postmaster runs on the data directory"
        postmaster = psutil.Process(pid)
        processes += [postmaster, *postmaster.children(recursive=True)]
        return processes


def _environment(data_dir: Path, port: int) -> dict[str, str]:
    env = {
        key: value
        for key, value in os.environ.items()
        if key not in {"DATABASE_URL", "REDIS_URL"} and not key.startswith("C3DSIM_")
    }
    env.update(
        C3DSIM_DATA_DIR=str(data_dir),
        PORT=str(port),
        C3DSIM_WORKER_CONCURRENCY="1",
        PYTHONUNBUFFERED="1",
    )
    # The corpus setting is the suite's, not the service's: keep it.
    if "C3DSIM_CORPUS" in os.environ:
        env["C3DSIM_CORPUS"] = os.environ["C3DSIM_CORPUS"]
    return env


def _start(base: Path) -> Runner:
    data_dir = base / "data"
    port = free_port()
    log = base / "runner.log"
    with open(log, "wb") as out:
        process = subprocess.Popen(
            [sys.executable, "-m", "devstack.run"],
            cwd=REPO,
            env=_environment(data_dir, port),
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            # A group of its own, as `make run` has in a terminal: a Ctrl-C is
            # sent to the group, never to the suite.
            process_group=0,
        )
    runner = Runner(process, data_dir, f"http://127.0.0.1:{port}", log)
    deadline = time.monotonic() + START_TIMEOUT_S
    while "c3dsim is serving on" not in runner.output:
        assert process.poll() is None, f"the runner exited ({process.returncode}):\n{runner.output}"
        assert time.monotonic() < deadline, f"not serving after {START_TIMEOUT_S:g} s"
        time.sleep(0.2)
    return runner


def _gone(processes: list[psutil.Process], timeout_s: float) -> list[psutil.Process]:
    """The processes still running (zombies count as gone) after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        alive = []
        for process in processes:
            try:
                if process.status() != psutil.STATUS_ZOMBIE:
                    alive.append(process)
            except psutil.NoSuchProcess:
                pass
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


def _mentioning(data_dir: Path) -> list[psutil.Process]:
    """Any process whose command line names the data directory (servers started on it)."""
    found = []
    for process in psutil.process_iter(["cmdline", "status"]):
        cmdline = process.info["cmdline"] or []
        if process.info["status"] != psutil.STATUS_ZOMBIE and any(
            str(data_dir) in part for part in cmdline
        ):
            found.append(process)
    return found


@pytest.fixture
def runner(tmp_path: Path) -> Iterator[Runner]:
    runner = _start(tmp_path)
    yield runner
    if runner.process.poll() is None:
        processes = runner.stack()
        runner.process.terminate()
        runner.process.wait(STOP_TIMEOUT_S)
        for process in _gone(processes, 10):
            process.kill()


def _keys(data_dir: Path, *args: str) -> subprocess.CompletedProcess[str]:
    """``c3dsim keys ...`` as a user runs it: no DATABASE_URL, only the data directory."""
    env = _environment(data_dir, 0)
    del env["PORT"]
    return subprocess.run(
        [sys.executable, "-m", "cli", "keys", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_the_banners_keys_command_makes_a_key_the_running_api_accepts_and_sigterm_stops_cleanly(
    runner: Runner,
) -> None:
    pgdata = embedded_pgdata(runner.data_dir)
    banner = runner.banner()
    first_key = re.search(r"API key   (c3d_\S+)", banner)
    assert first_key is not None, banner
    # The command the banner prints, run as printed (from the checkout, where
    # `make run` runs): it names the data directory, since it is not ./data.
    command = re.search(r"more: `(.+)`", banner)
    assert command is not None, banner
    printed = command.group(1)
    assert f"C3DSIM_DATA_DIR={runner.data_dir.resolve()}" in printed
    env = {k: v for k, v in os.environ.items() if k not in {"DATABASE_URL", "C3DSIM_DATA_DIR"}}
    made = subprocess.run(
        ["bash", "-c", printed.replace("NAME", "lab2")],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert made.returncode == 0, made.stderr
    key = made.stdout.strip()
    assert key.startswith("c3d_") and key != first_key.group(1)
    # It says which database it used: make run's, joined while it serves.
    assert f"using the embedded PostgreSQL in {pgdata} (running" in made.stderr

    listed = httpx.get(
        f"{runner.url}/v1/recordings", headers={"Authorization": f"Bearer {key}"}, timeout=30
    )
    assert listed.status_code == 200, listed.text
    assert listed.json()["items"] == []  # lab2 is a new tenant: nothing of default's
    refused = httpx.get(
        f"{runner.url}/v1/recordings", headers={"Authorization": f"Bearer {key}x"}, timeout=30
    )
    assert refused.status_code == 401
    # The command joined make run's server and left it running.
    assert postmaster_pid(pgdata) is not None

    processes = runner.stack()
    runner.process.send_signal(signal.SIGTERM)
    assert runner.process.wait(STOP_TIMEOUT_S) == 0, runner.output
    assert "Traceback" not in runner.output
    assert "exited with" not in runner.output
    assert "c3dsim stopped." in runner.output
    assert _gone(processes, 10) == []

    # Not running now: the keys command starts the embedded server, uses it, stops it.
    listing = _keys(runner.data_dir, "list", "--tenant", "lab2")
    assert listing.returncode == 0, listing.stderr
    assert "is not running: started for this command, stopped after" in listing.stderr
    rows = [line.split() for line in listing.stdout.splitlines()[1:]]
    assert [(row[1], row[2]) for row in rows] == [(key[:12], "lab2")]
    assert postmaster_pid(pgdata) is None
    assert _mentioning(runner.data_dir) == []


def test_kill_9_of_the_runner_leaves_no_process_of_the_stack(runner: Runner) -> None:
    processes = runner.stack()
    names = {p.name() for p in processes}
    commands = " | ".join(" ".join(p.cmdline()) for p in processes)
    # What is checked: the runner, the guard, the API, the worker (and whatever
    # they started), Redis, the postmaster and its own processes.
    assert {"redis-server", "postgres"} <= names, names
    for part in ("-m devstack.run", "-m devstack.guard", "-m uvicorn", "-m celery"):
        assert part in commands, commands

    runner.process.kill()
    assert runner.process.wait(10) == -signal.SIGKILL
    alive = _gone(processes, ORPHAN_TIMEOUT_S)
    assert alive == [], [(p.pid, p.cmdline()) for p in alive]
    assert _mentioning(runner.data_dir) == []
    # The port is free again: nothing answers there.
    with pytest.raises(httpx.TransportError):
        httpx.get(f"{runner.url}/healthz", timeout=2)


def test_ctrl_c_stops_everything_with_exit_0_and_no_error(runner: Runner) -> None:
    processes = runner.stack()
    # A terminal's Ctrl-C: SIGINT to the foreground process group.
    os.killpg(runner.process.pid, signal.SIGINT)
    assert runner.process.wait(STOP_TIMEOUT_S) == 0, runner.output
    output = runner.output
    assert "SIGINT: stopping c3dsim..." in output
    assert "Traceback" not in output
    assert '"level": "ERROR"' not in output, output
    assert _gone(processes, 10) == []


def test_keys_say_where_to_look_when_the_data_directory_holds_no_database(
    tmp_path: Path,
) -> None:
    result = _keys(tmp_path / "nowhere", "list")
    assert result.returncode == 1
    assert f"{tmp_path / 'nowhere'} holds no embedded database" in result.stderr
    assert "`make run` makes one there on its first start" in result.stderr
    assert not (tmp_path / "nowhere").exists()


def test_a_restart_banner_prints_the_same_keys_command_as_the_first(tmp_path: Path) -> None:
    """The first start's command is run above; a restart (no key made) prints the same one."""
    from devstack.run import _key_banner, keys_command
    from services.settings import Settings

    settings = Settings.model_validate({"C3DSIM_DATA_DIR": str(tmp_path / "data")})
    command = keys_command(settings)
    assert command.startswith(f"C3DSIM_DATA_DIR={(tmp_path / 'data').resolve()} ")
    assert command.endswith("c3dsim keys create --tenant NAME")
    assert f"`{command}` makes one" in _key_banner("http://127.0.0.1:1", None, settings)
    assert f"more: `{command}`" in _key_banner("http://127.0.0.1:1", "c3d_x", settings)
    # The default data directory (./data of the checkout): nothing to spell out.
    default = Settings.model_validate({"C3DSIM_DATA_DIR": "data"})
    assert keys_command(default).split()[1:] == ["keys", "create", "--tenant", "NAME"]
