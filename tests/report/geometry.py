"""Where a chart's text lands, and what it must not cover: from the SVG markup or a browser.

A chart's layout is right when every label lies inside its SVG's viewBox and no
label overlaps another label, the plot area (``rect.plot``) or a bar. The boxes
come either from the markup (each ``<text>``'s x, y, anchor and font, through
``services.report.text``'s estimate) or from Chromium's ``getBBox`` (the
page's own fonts; ``tests.report.browser.Chromium.measure``).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from itertools import combinations
from typing import Any, cast

from services.report.svg import box_of
from services.report.text import Anchor, Baseline, Box

SVG = "{http://www.w3.org/2000/svg}"
# Less than this much overlap (px) is rounding, not a collision a reader sees.
SLACK = 0.5


@dataclass(frozen=True, slots=True)
class Label:
    text: str
    css_class: str
    box: Box


@dataclass
class Chart:
    """One SVG: its viewBox, its labels and the areas they must keep off."""

    css_class: str
    aria_label: str
    width: float
    height: float
    labels: list[Label] = field(default_factory=list)
    plots: list[Box] = field(default_factory=list)
    bars: list[Box] = field(default_factory=list)


def _rect(element: ET.Element) -> Box:
    x, y = float(element.attrib["x"]), float(element.attrib["y"])
    return Box(x, y, x + float(element.attrib["width"]), y + float(element.attrib["height"]))


def charts_in(markup: str) -> list[tuple[ET.Element, Chart]]:
    """Every ``<svg>`` of a page (or one SVG), with its labels' estimated boxes."""
    found = []
    for svg in re.findall(r"<svg\b.*?</svg>", markup, flags=re.S):
        root = ET.fromstring(svg)
        _, _, width, height = (float(v) for v in root.attrib["viewBox"].split())
        css, name = root.attrib.get("class", ""), root.attrib.get("aria-label", "")
        chart = Chart(css, name, width, height)
        for element in root.iter():
            tag = element.tag.removeprefix(SVG)
            css = element.attrib.get("class", "")
            if tag == "text":
                content = "".join(element.itertext())
                box = box_of(
                    float(element.attrib["x"]),
                    float(element.attrib["y"]),
                    content,
                    css,
                    anchor=cast(Anchor, element.attrib.get("text-anchor", "start")),
                    baseline=cast(Baseline, element.attrib.get("dominant-baseline", "alphabetic")),
                )
                chart.labels.append(Label(content, css, box))
            elif tag == "rect" and "plot" in css.split():
                chart.plots.append(_rect(element))
            elif tag == "rect" and "bar" in css.split() and float(element.attrib["width"]) > 0:
                chart.bars.append(_rect(element))
        found.append((root, chart))
    return found


def measured_chart(found: dict[str, Any]) -> Chart:
    """A chart as ``tests.report.browser``'s measuring script reports it."""

    def box(b: dict[str, float]) -> Box:
        return Box(b["x"], b["y"], b["x"] + b["width"], b["y"] + b["height"])

    return Chart(
        found["class"],
        found["aria"],
        found["width"],
        found["height"],
        [Label(t["text"], t["class"], box(t)) for t in found["texts"]],
        [box(b) for b in found["plots"]],
        [box(b) for b in found["bars"]],
    )


def _overlap(a: Box, b: Box) -> bool:
    return min(a.x1, b.x1) - max(a.x0, b.x0) > SLACK and min(a.y1, b.y1) - max(a.y0, b.y0) > SLACK


def problems(chart: Chart) -> list[str]:
    """What is wrong with the chart's layout, in words (empty: nothing)."""
    found = []
    view = Box(-SLACK, -SLACK, chart.width + SLACK, chart.height + SLACK)
    name = f"{chart.aria_label!r}"
    for label in chart.labels:
        if not label.box.inside(view):
            found.append(f"{name}: {label.text!r} leaves the viewBox: {label.box}")
        # "no samples" is written inside an empty plot on purpose.
        if "empty" not in label.css_class.split():
            for plot in chart.plots:
                if _overlap(label.box, plot):
                    found.append(f"{name}: {label.text!r} overlaps the plot area {plot}")
        for bar in chart.bars:
            if _overlap(label.box, bar):
                found.append(f"{name}: {label.text!r} overlaps a bar {bar}")
    for a, b in combinations(chart.labels, 2):
        if _overlap(a.box, b.box):
            found.append(f"{name}: {a.text!r} overlaps {b.text!r}")
    return found
