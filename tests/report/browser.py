"""Headless Chromium (Debian's ``chromium``; ``make chromium`` installs it) for the report tests."""

from __future__ import annotations

import html
import json
import os
import re
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = Path(os.environ.get("C3DSIM_CHROMIUM", "/usr/bin/chromium"))
_TIMEOUT_S = 120.0
# Added to a copy of a page by ``measure``: every SVG's viewBox, and the box
# Chromium laid out for each of its texts, plot areas, bars and clusters.
_MEASURE = """<script>
const box = (e) => {
  const b = e.getBBox();
  return {x: b.x, y: b.y, width: b.width, height: b.height};
};
const found = [];
for (const svg of document.querySelectorAll("svg")) {
  const view = svg.viewBox.baseVal;
  const figure = svg.closest("figure");
  found.push({
    class: svg.getAttribute("class") || "", aria: svg.getAttribute("aria-label") || "",
    width: view.width, height: view.height,
    marker: figure ? figure.dataset.marker || null : null,
    texts: [...svg.querySelectorAll("text")].map((t) => ({
      text: t.textContent, class: t.getAttribute("class") || "", ...box(t)})),
    plots: [...svg.querySelectorAll("rect.plot")].map(box),
    bars: [...svg.querySelectorAll("rect.bar")].filter((r) => r.width.baseVal.value > 0).map(box),
    clusters: [...svg.querySelectorAll("rect.cluster[data-start-pct]")].map((r) => ({
      start_pct: Number(r.dataset.startPct), end_pct: Number(r.dataset.endPct),
      axis: r.dataset.axis || null, ...box(r)})),
  });
}
const out = document.createElement("pre");
out.id = "measured";
out.textContent = JSON.stringify(found);
document.body.appendChild(out);
</script>"""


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

    def measure(self, page: Path) -> list[dict[str, Any]]:
        """Every SVG of ``page`` as Chromium laid it out (``_MEASURE`` above).

        The page holds no script and forbids one (its Content-Security-Policy):
        the measuring script goes into a copy without that policy, beside it.
        """
        markup = page.read_text(encoding="utf-8")
        markup, policies = re.subn(r'<meta http-equiv="Content-Security-Policy"[^>]*>', "", markup)
        assert policies == 1, "the page should carry its Content-Security-Policy"
        copy = page.with_name(f"{page.stem}-measured.html")
        copy.write_text(markup.replace("</body>", _MEASURE + "</body>"), encoding="utf-8")
        dom, _ = self.dump_dom(copy.as_uri())
        found = re.search(r'<pre id="measured">(.*?)</pre>', dom, flags=re.S)
        assert found is not None, "the measuring script did not run"
        measured: list[dict[str, Any]] = json.loads(html.unescape(found.group(1)))
        return measured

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
