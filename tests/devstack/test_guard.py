"""The guard: an embedded PostgreSQL stops when the last process using it ends, however it ends."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from devstack.guard import postmaster_pid
from devstack.servers import embedded_pgdata
from tests.conftest import REPO

pytestmark = pytest.mark.timeout(300)

# A process that starts (or joins) the embedded PostgreSQL on a data directory,
# says so, and waits to be killed.
_USER = """
import sys, time
from pathlib import Path
from devstack.servers import start_postgres
start_postgres(Path(sys.argv[1]))
print("up", flush=True)
time.sleep(600)
"""


def _user(data_dir: Path) -> subprocess.Popen[str]:
    process = subprocess.Popen(
        [sys.executable, "-c", _USER, str(data_dir)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stdin=subprocess.DEVNULL,
        text=True,
    )
    assert process.stdout is not None
    assert process.stdout.readline() == "up\n"
    return process


def _stopped(pid: int, timeout_s: float) -> bool:
    try:
        psutil.Process(pid).wait(timeout_s)
    except psutil.NoSuchProcess:
        pass
    except psutil.TimeoutExpired:
        return False
    return True


def test_a_killed_user_leaves_the_server_to_the_others_and_the_last_one_stops_it(
    tmp_path: Path,
) -> None:
    first = _user(tmp_path)
    pid = postmaster_pid(embedded_pgdata(tmp_path))
    assert pid is not None
    second = _user(tmp_path)  # joins the running server (as `c3dsim keys` joins make run's)
    assert postmaster_pid(embedded_pgdata(tmp_path)) == pid
    try:
        first.send_signal(signal.SIGKILL)
        first.wait(10)
        # The first one's guard finds the second still using it: it keeps running.
        time.sleep(3)
        assert postmaster_pid(embedded_pgdata(tmp_path)) == pid
        second.send_signal(signal.SIGKILL)
        second.wait(10)
        # The last user gone: its guard stops the server (a fast shutdown).
        assert _stopped(pid, 30)
        assert postmaster_pid(embedded_pgdata(tmp_path)) is None
    finally:
        for process in (first, second):
            if process.poll() is None:
                process.kill()
                process.wait()
