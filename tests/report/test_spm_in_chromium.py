"""Issue 14's report in headless Chromium: the SPM charts and the decomposition table of a real
comparison, as the browser lays them out.

The synthetic rower whose arms pull 0.3 late against the same rower, both with
3 % stroke-to-stroke variability (identical strokes are degenerate for SPM),
strokes from catch to catch; the page is rendered from that result and its
curves as the API renders it, opened from a file, screenshot, and measured:
Chromium's own boxes of every cluster, plot area and label (``getBBox``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import Analysis
from services.results.model import MarkerHotelling
from services.synth import LateArms, synth_rowing
from tests.report.browser import Chromium, chromium  # noqa: F401 (a fixture)
from tests.report.geometry import charts_in, measured_chart, problems
from tests.report.pages import render
from tests.report.png import read_png

OPTIONS: dict[str, Any] = {
    "cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"},
    "spm": {"alpha": 0.05, "test": "hotellings2"},
}
HANDS = ("HANDLE", "LWRI", "RWRI")
WIDTH, HEIGHT = 1280, 6400
PLOT = np.array([0xFA, 0xFB, 0xFC])  # svg .plot's fill
CLUSTER = np.array([0xF0, 0xB4, 0x29])  # svg rect.cluster's, at 0.35 opacity over the plot
ROUNDED = 1.5  # px: how far out Chromium's box of a text may lie from the layout's estimate


@pytest.fixture(scope="module")
def rowed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Analysis]:
    reference = synth_rowing(variability=0.03).as_recording()
    candidate = synth_rowing(variability=0.03, perturbations=[LateArms(0.3)]).as_recording()
    page, analysis = render(reference, candidate, OPTIONS, ",".join(HANDS))
    path = tmp_path_factory.mktemp("spm-report") / "report.html"
    path.write_text(page, encoding="utf-8")
    return path, analysis


def _hotelling(analysis: Analysis, label: str) -> MarkerHotelling:
    assert analysis.result.spm is not None
    (entry,) = [e for e in analysis.result.spm.markers if e.label == label]
    assert isinstance(entry, MarkerHotelling)
    return entry


def test_the_screenshot_shows_the_spm_charts_and_the_decomposition_table(
    rowed: tuple[Path, Analysis],
    chromium: Chromium,  # noqa: F811
    tmp_path: Path,
    report: Callable[[str], None],
) -> None:
    page, analysis = rowed
    shot = tmp_path / "spm-report.png"
    chromium.screenshot(page.as_uri(), shot, WIDTH, HEIGHT)
    rgb = read_png(shot.read_bytes())[..., :3].astype(np.int64)
    assert rgb.shape[:2] == (HEIGHT, WIDTH)
    assert (rgb != 255).any(axis=2).mean() > 0.05  # not blank
    # The clusters are painted: the cluster colour over the plot's, as CSS composites it.
    blend = 0.35 * CLUSTER + 0.65 * PLOT
    painted = int((np.abs(rgb - blend) <= 2).all(axis=2).sum())
    clusters = [c for label in HANDS for c in _hotelling(analysis, label).clusters]
    spans = [c.end_pct - c.start_pct for c in clusters]
    # Each cluster's share of a 492 px wide, 150 px high plot, less what is drawn over it
    # (grid lines, the curve, the threshold) and its anti-aliased edges.
    expected = sum(spans) / 100.0 * 492.0 * 150.0
    assert 0.7 * expected < painted <= expected + 3 * 150 * len(spans)
    report(f"spm report: {painted} cluster pixels painted of {expected:.0f} expected; {shot}")
    markup = page.read_text(encoding="utf-8")
    assert 'data-section="spm"' in markup and 'data-table="difference"' in markup


def test_in_chromium_the_clusters_lie_at_the_results_percentages_and_no_label_collides(
    rowed: tuple[Path, Analysis],
    chromium: Chromium,  # noqa: F811
) -> None:
    page, analysis = rowed
    measured = chromium.measure(page)
    spm_charts = {svg["marker"]: svg for svg in measured if "spm" in svg["class"].split()}
    assert set(spm_charts) == set(HANDS)
    for label in HANDS:
        entry = _hotelling(analysis, label)
        # Issue 14's must-show 4: the late arms differ in the drive, the first third.
        assert entry.clusters and all(c.end_pct <= 100.0 / 3.0 for c in entry.clusters)
        svg = spm_charts[label]
        (plot,) = svg["plots"]
        drawn = svg["clusters"]
        assert [(c["start_pct"], c["end_pct"]) for c in drawn] == [
            (c.start_pct, c.end_pct) for c in entry.clusters
        ]
        for rect, cluster in zip(drawn, entry.clusters, strict=True):
            # Where Chromium put each rectangle is its % through the plot's x axis.
            left = plot["x"] + plot["width"] * cluster.start_pct / 100.0
            width = plot["width"] * (cluster.end_pct - cluster.start_pct) / 100.0
            assert rect["x"] == pytest.approx(left, abs=0.1)
            assert rect["width"] == pytest.approx(width, abs=0.15)
            assert rect["y"] == plot["y"] and rect["height"] == plot["height"]
    # Every chart of the page, with the fonts Chromium used: no label overlaps another,
    # a plot area or a bar, and none leaves its SVG.
    assert len(measured) > 10
    assert [p for svg in measured for p in problems(measured_chart(svg))] == []
    # The layout's own estimate of each label holds what Chromium drew, to the pixel
    # Chromium rounds a text's box out to at small sizes.
    estimated = [chart for _, chart in charts_in(page.read_text(encoding="utf-8"))]
    assert len(estimated) == len(measured)
    for guess, svg in zip(estimated, measured, strict=True):
        real = measured_chart(svg)
        assert [label.text for label in guess.labels] == [label.text for label in real.labels]
        for mine, theirs in zip(guess.labels, real.labels, strict=True):
            assert theirs.box.x0 >= mine.box.x0 - ROUNDED and theirs.box.x1 <= mine.box.x1 + ROUNDED
            assert theirs.box.y0 >= mine.box.y0 - ROUNDED and theirs.box.y1 <= mine.box.y1 + ROUNDED
