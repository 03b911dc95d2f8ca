"""``/docs`` works without internet: headless Chromium with every address but loopback cut off.

The browser gets a proxy that does not exist for every host but loopback
(Chromium never proxies loopback) and a resolver that finds no name: a page
that needed a CDN would stay blank. It must render the operations, with
their paths, from the running stack's own files.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tests.e2e.stack import Stack
from tests.report.browser import Chromium, chromium  # noqa: F401 (a fixture)
from tests.report.png import read_png

pytestmark = pytest.mark.timeout(300)

NO_NETWORK = (
    "--proxy-server=127.0.0.1:9",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    # Swagger UI fetches /openapi.json and renders after the page's load event.
    "--virtual-time-budget=15000",
)
WIDTH, HEIGHT = 1280, 1600


@pytest.fixture
def offline(chromium: Chromium) -> Chromium:  # noqa: F811
    return dataclasses.replace(chromium, extra=NO_NETWORK)


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_the_docs_render_the_operations_with_the_network_off(
    stack: Stack, offline: Chromium, tmp_path: Path, page: str
) -> None:
    url = f"{stack.url}{page}"
    dom, dom_s = offline.dump_dom(url)
    assert "/v1/comparisons" in dom, dom[-3000:]
    assert "/v1/recordings/{recording_id}" in dom
    assert "Ask for a comparison" in dom  # an operation's summary, rendered

    shot = tmp_path / "docs.png"
    offline.screenshot(url, shot, WIDTH, HEIGHT)
    pixels = read_png(shot.read_bytes())[..., :3].astype(np.int16)
    assert pixels.shape[:2] == (HEIGHT, WIDTH)
    # Not blank: a good share of the page is not the background colour, and it has colours.
    background = np.median(pixels.reshape(-1, 3), axis=0)
    inked = np.abs(pixels - background).sum(axis=2) > 60
    colours = len(np.unique(pixels.reshape(-1, 3)[::97], axis=0))
    print(f"{page} offline: dump-dom {dom_s:.1f} s, {inked.mean():.1%} inked, {colours} colours")
    assert inked.mean() > 0.01 and colours > 20
