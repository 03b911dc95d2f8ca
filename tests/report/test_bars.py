"""Bar charts: r near 1 drawn so that it separates, and value and label columns that fit."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

from services.report.bars import Bar, DissimilarityScale, bar_chart
from services.report.text import text_width
from tests.report.geometry import SVG, charts_in, problems

PX = 0.051  # coordinates are written to 0.1 px


def _rects(svg: str) -> dict[str, ET.Element]:
    return {r.attrib["data-label"]: r for r in ET.fromstring(svg).iter(f"{SVG}rect")}


def _ticks(svg: str) -> list[str]:
    texts = ET.fromstring(svg).iter(f"{SVG}text")
    return [t.text or "" for t in texts if t.attrib.get("class") == "tick"]


def test_r_bars_of_0_99_and_above_are_a_decade_of_1_minus_r_apart() -> None:
    values = {"a": 0.9, "b": 0.99, "c": 0.999, "d": 0.9999}
    scale = DissimilarityScale.over(list(values.values()))
    assert (scale.low, scale.high) == (-4, -1.0)
    svg = bar_chart(
        [Bar(k, v, f"{v}", k) for k, v in values.items()],
        title="r",
        scale=scale,
        label_width=150.0,
        value_width=70.0,
    )
    rects = _rects(svg)
    # The bar area runs from 150 to 490 px; a bar is log10(1 - r) from 10^-4 at its left.
    for label, r in values.items():
        length = 340.0 * (math.log10(1.0 - r) + 4.0) / 3.0
        assert float(rects[label].attrib["x"]) == 150.0
        assert float(rects[label].attrib["width"]) == pytest.approx(length, abs=PX)
        assert float(rects[label].attrib["data-value"]) == r  # the value, not its drawing
    # Evenly spaced: on a 0-1 scale the four would differ by at most 34 px of 340.
    widths = sorted(float(r.attrib["width"]) for r in rects.values())
    assert widths[1] - widths[0] == pytest.approx(340.0 / 3.0, abs=2 * PX)
    assert _ticks(svg) == ["0.9999", "0.999", "0.99", "0.9"]


def test_identical_and_opposite_curves_sit_at_the_ends_of_the_r_scale() -> None:
    scale = DissimilarityScale.over([1.0, 0.5, -1.0])
    # 1 - r from the decade below 0.5 up to 2 (r = -1), the largest there is.
    assert scale.low == -1 and scale.high == pytest.approx(math.log10(2.0))
    assert scale.unit(1.0) == 0.0  # identical: no bar
    assert scale.unit(-1.0) == pytest.approx(1.0)
    assert scale.unit(0.0) == pytest.approx(1.0 / (1.0 + math.log10(2.0)))
    assert [label for _, label in scale.ticks()] == ["0.9", "0", "−1"]
    # Nothing but r = 1: one decade at the floor, and no bar at all.
    only = DissimilarityScale.over([1.0, 1.0])
    assert (only.low, only.unit(1.0)) == (-6, 0.0)


def test_a_value_with_a_long_text_widens_its_column_instead_of_being_clipped() -> None:
    # The least similar cycle's bar runs to the end of the bar area (1 - r = 0.01, the
    # top decade), and its text after it.
    text = "0.9900 (least similar)"
    svg = bar_chart(
        [Bar("cycle 0", 0.99, text, ""), Bar("cycle 1", 0.9991, "0.9991 (most similar)", "")],
        title="Pearson r per cycle",
        scale=DissimilarityScale.over([0.99, 0.9991]),
    )
    root = ET.fromstring(svg)
    width = float(root.attrib["width"])
    rect = next(r for r in root.iter(f"{SVG}rect") if r.attrib["data-label"] == "cycle 0")
    (label,) = [t for t in root.iter(f"{SVG}text") if t.text == text]
    # The text starts 4 px after its bar and ends inside the SVG, with the font's widths.
    end = float(rect.attrib["x"]) + float(rect.attrib["width"])
    assert float(label.attrib["x"]) == pytest.approx(end + 4.0, abs=2 * PX)
    assert end + 4.0 + text_width(text, 11.0) <= width
    assert width - end > 70.0  # wider than the column's least
    assert [p for _, chart in charts_in(svg) for p in problems(chart)] == []


def test_a_long_label_is_shortened_with_an_ellipsis_and_kept_whole_in_its_data() -> None:
    long = "Subject01:LeftAnteriorSuperiorIliacSpineMarker"
    svg = bar_chart([Bar(long, 0.5, "0.5000", long)], title="r", domain=(0.0, 1.0))
    root = ET.fromstring(svg)
    (rect,) = root.iter(f"{SVG}rect")
    assert rect.attrib["data-label"] == long
    texts = root.iter(f"{SVG}text")
    (shown,) = [t.text or "" for t in texts if t.attrib.get("class") == "bar-label"]
    assert shown.endswith("…") and long.startswith(shown[:-1])
    assert float(rect.attrib["x"]) == 240.0  # the label column's widest
    assert [p for _, chart in charts_in(svg) for p in problems(chart)] == []
