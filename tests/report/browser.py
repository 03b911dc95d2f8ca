"""Headless Chromium (Debian's ``chromium``; ``make chromium`` installs it) for the report tests."""

from __future__ import annotations

import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

CHROMIUM = Path(os.environ.get("C3DSIM_CHROMIUM", "/usr/bin/chromium"))
_TIMEOUT_S = 120.0


@dataclass(frozen=True, slots=True)
class Chromium:
    executable: Path
    profile: Path  # a throwaway --user-data-dir
    extra: tuple[str, ...] = ()  # more switches, e.g. to take the network away

    def _run(self, *arguments: str) -> tuple[str, float]:
        command = [
            str(self.executable),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-quic",
            "--no-first-run",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={self.profile}",
            *self.extra,
            *arguments,
        ]
        started = time.monotonic()
        done = subprocess.run(command, capture_output=True, timeout=_TIMEOUT_S, check=False)
        elapsed = time.monotonic() - started
        if done.returncode != 0:
            tail = done.stderr.decode(errors="replace")[-2000:]
            raise AssertionError(f"chromium exited with {done.returncode}:\n{tail}")
        return done.stdout.decode(), elapsed

    def dump_dom(self, url: str) -> tuple[str, float]:
        """The DOM as Chromium built it from ``url``, serialised; and the seconds it took."""
        return self._run("--dump-dom", url)

    def screenshot(self, url: str, out: Path, width: int, height: int) -> float:
        """A PNG of ``url`` in a ``width`` x ``height`` window; the seconds it took."""
        _, elapsed = self._run(f"--screenshot={out}", f"--window-size={width},{height}", url)
        return elapsed


@pytest.fixture(scope="session")
def chromium(tmp_path_factory: pytest.TempPathFactory) -> Chromium:
    # A failure, not a skip: the browser test is the proof that the page renders.
    if not os.access(CHROMIUM, os.X_OK):
        pytest.fail(f"{CHROMIUM} is missing: `make chromium` installs Debian's chromium")
    return Chromium(CHROMIUM, tmp_path_factory.mktemp("chromium-profile"))
