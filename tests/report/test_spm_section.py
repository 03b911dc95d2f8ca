"""The report's SPM charts and decomposition table, from real comparisons: what they draw is
the result's numbers, placed through the chart's own axes, and no label collides.

The comparison is issue 14's: the treadmill walk's first half against its second,
with a 15 mm Hann bump on C7's vertical over 40-60 % of every candidate cycle.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from typing import Any

import numpy as np
import pytest

from services.analysis.pipeline import Analysis
from services.c3d.recording import Recording
from services.results.model import (
    MarkerHotelling,
    MarkerNotTested,
    MarkerTtest,
    SpmAxis,
)
from services.synth import LateArms, synth_rowing
from tests.analysis.halves import Half, hann_bump, treadmill_halves
from tests.report.dom import Element, elements
from tests.report.geometry import SVG, charts_in, problems
from tests.report.pages import render

TRUNK = "C7"
MARKERS = "C7,LASIS,T10"
EVENTS: dict[str, Any] = {"cycles": {"mode": "events"}}
# Pixel coordinates are written to 0.1 px: an edge is within 0.05 px of its value.
PX = 0.051


@pytest.fixture(scope="module")
def halves() -> tuple[Half, Half]:
    return treadmill_halves()


def _bumped(candidate: Half) -> Recording:
    column = candidate.recording.labels.index(TRUNK)
    positions = hann_bump(candidate.recording, candidate.cycles, column, 2, 15.0, 40.0, 60.0)
    return dataclasses.replace(candidate.recording, positions_mm=positions)


@pytest.fixture(scope="module")
def hotelling(halves: tuple[Half, Half]) -> tuple[str, Analysis]:
    reference, candidate = halves
    return render(reference.recording, _bumped(candidate), {**EVENTS, "spm": {}}, MARKERS)


@pytest.fixture(scope="module")
def per_axis(halves: tuple[Half, Half]) -> tuple[str, Analysis]:
    reference, candidate = halves
    options = {**EVENTS, "spm": {"test": "ttest2"}}
    return render(reference.recording, _bumped(candidate), options, MARKERS)


def _spm_svgs(page: str) -> dict[str, ET.Element]:
    """marker -> its SPM chart's SVG root."""
    found = {}
    for root, _ in charts_in(page):
        if "spm" in root.attrib["class"].split():
            label = root.attrib["aria-label"].split(" · ")[0]
            found[label] = root
    return found


def _plot(root: ET.Element) -> tuple[float, float, float, float]:
    (plot,) = [r for r in root.iter(f"{SVG}rect") if r.attrib.get("class") == "plot"]
    x, y = float(plot.attrib["x"]), float(plot.attrib["y"])
    return x, x + float(plot.attrib["width"]), y + float(plot.attrib["height"]), y


def _clusters(root: ET.Element) -> list[ET.Element]:
    return [r for r in root.iter(f"{SVG}rect") if "data-start-pct" in r.attrib]


def test_each_cluster_is_shaded_from_its_start_to_its_end_percent(
    hotelling: tuple[str, Analysis],
) -> None:
    page, analysis = hotelling
    spm = analysis.result.spm
    assert spm is not None and spm.test == "hotellings2"
    charts = _spm_svgs(page)
    assert set(charts) == set(MARKERS.split(","))
    by_label = {entry.label: entry for entry in spm.markers}
    shaded = 0
    for label, root in charts.items():
        entry = by_label[label]
        assert isinstance(entry, MarkerHotelling)
        x0, x1, y0, y1 = _plot(root)
        rects = _clusters(root)
        # The rectangles are the result's clusters, number for number, in order.
        drawn = [
            tuple(float(r.attrib[f"data-{key}"]) for key in ("start-pct", "end-pct", "p"))
            for r in rects
        ]
        assert drawn == [(c.start_pct, c.end_pct, c.p) for c in entry.clusters]
        for rect, cluster in zip(rects, entry.clusters, strict=True):
            # 0 % at the plot's left edge, 100 % at its right, over the plot's height.
            left = x0 + (x1 - x0) * cluster.start_pct / 100.0
            right = x0 + (x1 - x0) * cluster.end_pct / 100.0
            assert float(rect.attrib["x"]) == pytest.approx(left, abs=PX)
            assert float(rect.attrib["width"]) == pytest.approx(right - left, abs=2 * PX)
            assert float(rect.attrib["y"]) == y1
            assert float(rect.attrib["height"]) == pytest.approx(y0 - y1, abs=PX)
            shaded += 1
    # The bump is found (issue 14's must-show 2) and drawn; the halves' other two are not.
    trunk = by_label[TRUNK]
    assert isinstance(trunk, MarkerHotelling) and trunk.clusters
    assert shaded == len(trunk.clusters)


def test_the_threshold_and_the_statistic_share_the_charts_y_axis(
    hotelling: tuple[str, Analysis],
) -> None:
    page, analysis = hotelling
    spm, curves = analysis.result.spm, analysis.curves
    assert spm is not None and curves is not None and curves.spm_statistic is not None
    for label, root in _spm_svgs(page).items():
        entry = next(e for e in spm.markers if e.label == label)
        assert isinstance(entry, MarkerHotelling)
        x0, x1, y0, y1 = _plot(root)
        # The y axis runs from 0 at the bottom to 1.08 times the larger of the two at the top.
        top = 1.08 * max(entry.threshold, entry.max_statistic)

        def y(value: float, y0: float = y0, y1: float = y1, top: float = top) -> float:
            return y0 - (y0 - y1) * value / top

        (line,) = [e for e in root.iter(f"{SVG}line") if "data-threshold" in e.attrib]
        assert float(line.attrib["data-threshold"]) == entry.threshold
        assert float(line.attrib["y1"]) == pytest.approx(y(entry.threshold), abs=PX)
        (curve,) = list(root.iter(f"{SVG}polyline"))
        points = np.array([p.split(",") for p in curve.attrib["points"].split()], dtype=float)
        stored = curves.spm_statistic[curves.labels.index(label)].astype(np.float64)
        assert len(points) == spm.points == len(stored) == 101
        assert points[:, 0] == pytest.approx(np.linspace(x0, x1, 101), abs=PX)
        assert points[:, 1] == pytest.approx(y(stored), abs=PX)
        # The curve's peak is the result's max_statistic (the curves hold float32).
        assert points[:, 1].min() == pytest.approx(y(entry.max_statistic), abs=PX + 1e-3)


def test_with_t_each_axis_has_its_curve_its_plus_and_minus_threshold_and_signed_clusters(
    per_axis: tuple[str, Analysis],
) -> None:
    page, analysis = per_axis
    spm = analysis.result.spm
    assert spm is not None and spm.test == "ttest2"
    for label, root in _spm_svgs(page).items():
        entry = next(e for e in spm.markers if e.label == label)
        assert isinstance(entry, MarkerTtest)
        tested = {a: f for a, f in entry.per_axis.items() if isinstance(f, SpmAxis)}
        assert set(tested) == {"x", "y", "z"}  # the treadmill's markers move along all three
        curves = {e.attrib["data-axis"] for e in root.iter(f"{SVG}polyline")}
        assert curves == set(tested)
        thresholds = sorted(
            (e.attrib["data-axis"], float(e.attrib["data-threshold"]))
            for e in root.iter(f"{SVG}line")
            if "data-threshold" in e.attrib
        )
        assert thresholds == sorted(
            (a, sign * f.threshold) for a, f in tested.items() for sign in (1.0, -1.0)
        )
        drawn = sorted(
            (r.attrib["data-axis"], float(r.attrib["data-start-pct"]), int(r.attrib["data-sign"]))
            for r in _clusters(root)
        )
        assert drawn == sorted(
            (a, c.start_pct, c.sign) for a, f in tested.items() for c in f.clusters
        )
        # Symmetric: 0 in the middle of the plot.
        _, _, y0, y1 = _plot(root)
        y_ticks = [
            e
            for e in root.iter(f"{SVG}text")
            if e.attrib.get("class") == "tick" and e.attrib.get("dominant-baseline") == "middle"
        ]
        (zero,) = [e for e in y_ticks if e.text == "0"]
        assert float(zero.attrib["y"]) == pytest.approx((y0 + y1) / 2, abs=PX)
    trunk = next(e for e in spm.markers if e.label == TRUNK)
    assert isinstance(trunk, MarkerTtest)
    bump = trunk.per_axis["z"]
    # The bump raises the candidate: a positive cluster on the vertical.
    assert isinstance(bump, SpmAxis) and [c.sign for c in bump.clusters] == [1]


def test_no_chart_label_overlaps_another_the_plot_or_leaves_its_svg(
    hotelling: tuple[str, Analysis], per_axis: tuple[str, Analysis]
) -> None:
    for page, _ in (hotelling, per_axis):
        charts = charts_in(page)
        # Every chart of the page: bars, trajectories, mean cycles and the SPM charts.
        assert sum("spm" in root.attrib["class"].split() for root, _ in charts) == 3
        assert len(charts) > 20
        assert [p for _, chart in charts for p in problems(chart)] == []


def test_a_marker_without_a_test_says_why_in_words(halves: tuple[Half, Half]) -> None:
    reference, candidate = halves
    positions = candidate.recording.positions_mm.copy()
    column = candidate.recording.labels.index(TRUNK)
    # A gap in every candidate cycle but the last: one whole cycle is left to test.
    for cycle in candidate.cycles[:-1]:
        positions[(cycle.start + cycle.end) // 2, column] = np.nan
    gapped = dataclasses.replace(candidate.recording, positions_mm=positions)
    page, analysis = render(reference.recording, gapped, {**EVENTS, "spm": {}}, MARKERS)
    assert analysis.result.spm is not None
    entry = next(e for e in analysis.result.spm.markers if e.label == TRUNK)
    assert isinstance(entry, MarkerNotTested) and entry.reason == "too_few_cycles"
    assert entry.detail is not None
    (reason,) = [e for e in elements(page) if e.attrs.get("class") == "spm-reason"]
    assert reason.attrs["data-marker"] == TRUNK and reason.attrs["data-reason"] == "too_few_cycles"
    assert f"{TRUNK}: not tested, too few cycles for the test: {entry.detail}." == reason.text
    assert TRUNK not in _spm_svgs(page)  # no chart of numbers it does not have
    assert set(_spm_svgs(page)) == {"LASIS", "T10"}


def test_an_axis_the_rower_does_not_move_along_is_said_not_tested() -> None:
    reference = synth_rowing(variability=0.03).as_recording()
    candidate = synth_rowing(variability=0.03, perturbations=[LateArms(0.3)]).as_recording()
    options = {
        "cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"},
        "spm": {"test": "ttest2"},
    }
    page, analysis = render(reference, candidate, options, "HANDLE")
    assert analysis.result.spm is not None
    (entry,) = [e for e in analysis.result.spm.markers if e.label == "HANDLE"]
    assert isinstance(entry, MarkerTtest) and entry.axes == ["x", "z"]
    (root,) = _spm_svgs(page).values()
    assert {e.attrib["data-axis"] for e in root.iter(f"{SVG}polyline")} == {"x", "z"}
    (caption,) = [e for e in elements(page) if e.tag == "figcaption" and e.chart == "spm"]
    assert "y: not tested, it does not move: the marker does not move along y" in caption.text


def _cells(found: list[Element], table: str) -> dict[tuple[str, str], str]:
    tables = [e for e in found if e.tag == "table" and e.attrs.get("data-table") == table]
    (body,) = tables
    out = {}
    stack = list(body.children)
    while stack:
        e = stack.pop()
        stack += e.children
        if e.tag == "td" and "data-quantity" in e.attrs:
            out[(e.attrs["data-marker"], e.attrs["data-quantity"])] = e.attrs["data-value"]
    return out


def _expected(entry: Any, marker: str) -> dict[tuple[str, str], str]:
    def text(value: float | None) -> str:
        return "null" if value is None else repr(value)

    out = {}
    for k, axis in enumerate("xyz"):
        out[(marker, f"offset_mm.{axis}")] = text(entry.offset_mm[k])
        out[(marker, f"gain.{axis}")] = text(entry.gain[k])
    out[(marker, "timing")] = text(entry.timing)
    out[(marker, "shape_rmse_mm")] = text(entry.shape_rmse_mm)
    return out


def test_the_decomposition_table_holds_the_results_figures_and_explains_its_columns(
    hotelling: tuple[str, Analysis],
) -> None:
    page, analysis = hotelling
    difference = analysis.result.difference
    assert difference is not None and difference.timing_unit == "pct_cycle"
    found = elements(page)
    expected = _expected(difference.pooled, "pooled")
    by_label = {e.label: e for e in difference.per_marker}
    for label in MARKERS.split(","):
        expected |= _expected(by_label[label], label)
    assert _cells(found, "difference") == expected
    every: dict[tuple[str, str], str] = {}
    for entry in difference.per_marker:
        every |= _expected(entry, entry.label)
    assert _cells(found, "difference-all") == every
    (columns,) = [e for e in found if e.tag == "ul" and e.attrs.get("class") == "columns"]
    assert [c.text.split(":")[0] for c in columns.children] == [
        "offset x, y, z (mm)",
        "gain x, y, z",
        "timing (% of the cycle)",
        "shape RMSE (mm)",
    ]
    # The bump moves C7 up over a fifth of the cycle: its mean vertical offset is positive.
    assert by_label[TRUNK].offset_mm is not None and by_label[TRUNK].offset_mm[2] > 1.0


def test_without_cycles_the_timing_is_in_seconds(treadmill: Recording) -> None:
    late = dataclasses.replace(treadmill, positions_mm=treadmill.positions_mm[12:].copy())
    page, analysis = render(treadmill, late, {"difference": True}, "LASIS")
    difference = analysis.result.difference
    assert difference is not None and difference.timing_unit == "s"
    assert analysis.result.spm is None and 'data-section="spm"' not in page
    found = elements(page)
    assert _cells(found, "difference") == (
        _expected(difference.pooled, "pooled")
        | _expected(next(e for e in difference.per_marker if e.label == "LASIS"), "LASIS")
    )
    assert any(e.tag == "th" and e.text == "timing (s)" for e in found)


def test_a_t2_far_above_its_threshold_is_drawn_on_a_square_root_scale() -> None:
    reference = synth_rowing(variability=0.03).as_recording()
    candidate = synth_rowing(variability=0.03, perturbations=[LateArms(0.3)]).as_recording()
    options = {"cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"}, "spm": {}}
    page, analysis = render(reference, candidate, options, "HANDLE")
    assert analysis.result.spm is not None and analysis.curves is not None
    entry = next(e for e in analysis.result.spm.markers if e.label == "HANDLE")
    assert isinstance(entry, MarkerHotelling)
    # The late arms: T² peaks some 250 times its threshold, which a linear axis lays on 0.
    assert entry.max_statistic > 100 * entry.threshold
    (root,) = _spm_svgs(page).values()
    _, _, y0, y1 = _plot(root)
    top = 1.08 * np.sqrt(entry.max_statistic)

    def y(value: Any) -> Any:
        return y0 - (y0 - y1) * np.sqrt(value) / top

    (line,) = [e for e in root.iter(f"{SVG}line") if "data-threshold" in e.attrib]
    assert float(line.attrib["y1"]) == pytest.approx(y(entry.threshold), abs=PX)
    assert y0 - float(line.attrib["y1"]) > 5.0  # clear of the zero line
    (curve,) = list(root.iter(f"{SVG}polyline"))
    points = np.array([p.split(",") for p in curve.attrib["points"].split()], dtype=float)
    stored = analysis.curves.spm_statistic
    assert stored is not None
    expected = y(np.maximum(stored[analysis.curves.labels.index("HANDLE")], 0.0))
    assert points[:, 1] == pytest.approx(expected, abs=PX)
    # Each y tick is labelled with the T² it stands for, at the root of that T².
    y_ticks = [
        e
        for e in root.iter(f"{SVG}text")
        if e.attrib.get("class") == "tick" and e.attrib.get("dominant-baseline") == "middle"
    ]
    assert len(y_ticks) >= 3
    for tick in y_ticks:
        assert float(tick.attrib["y"]) == pytest.approx(y(float(tick.text or "")), abs=PX)
    assert "T², square-root scale" in [t.text for t in root.iter(f"{SVG}text")]
    assert [p for _, chart in charts_in(page) for p in problems(chart)] == []
