"""The SVG builders: scales land the data range on the plot area, gaps split the lines."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from services.report.bars import Bar, bar_chart
from services.report.svg import (
    Frame,
    Scale,
    Series,
    downsample,
    line_panel,
    segments,
    ticks,
)

SVG = "{http://www.w3.org/2000/svg}"


def _points(polyline: ET.Element) -> np.ndarray:
    return np.array(
        [[float(v) for v in pair.split(",")] for pair in polyline.attrib["points"].split()]
    )


def test_scale_maps_the_domain_ends_onto_the_range_ends() -> None:
    scale = Scale(-3.0, 7.0, 50.0, 350.0)
    assert scale(-3.0) == 50.0
    assert scale(7.0) == 350.0
    assert scale(2.0) == 200.0
    # An SVG y axis runs downwards: the larger value is the smaller pixel.
    y = Scale(10.0, 20.0, 140.0, 20.0)
    assert (y(10.0), y(20.0), y(15.0)) == (140.0, 20.0, 80.0)
    assert list(y.array(np.array([10.0, 20.0]))) == [140.0, 20.0]


def test_a_flat_domain_maps_to_the_middle() -> None:
    assert Scale(5.0, 5.0, 0.0, 100.0)(5.0) == 50.0
    assert list(Scale(5.0, 5.0, 0.0, 100.0).array(np.array([5.0, 5.0]))) == [50.0, 50.0]


def test_line_panel_puts_the_data_range_exactly_on_the_plot_area() -> None:
    frame = Frame(width=400.0, height=200.0, left=50.0, right=10.0, top=20.0, bottom=30.0)
    t = np.linspace(2.0, 12.0, 101)
    y = 100.0 + 40.0 * np.sin(t)
    svg = line_panel(
        [Series(t, y, "reference", {"data-role": "reference"})],
        title="t",
        x_label="s",
        y_label="mm",
        frame=frame,
    )
    root = ET.fromstring(svg)
    assert root.attrib["viewBox"] == "0 0 400.0 200.0"
    (polyline,) = root.iter(f"{SVG}polyline")
    points = _points(polyline)
    assert len(points) == 101 == int(polyline.attrib["data-points"])
    assert points[:, 0].min() == 50.0 and points[:, 0].max() == 390.0
    # The smallest y value sits on the bottom edge, the largest on the top edge.
    assert points[np.argmin(y), 1] == 170.0 and points[np.argmax(y), 1] == 20.0
    expected = 170.0 - (y - y.min()) / (y.max() - y.min()) * 150.0
    assert np.allclose(points[:, 1], expected, atol=0.05)


def test_segments_split_at_every_gap() -> None:
    x = np.arange(10.0)
    y = np.array([1, 2, np.nan, 4, 5, 6, np.nan, np.nan, 9, 10], dtype=float)
    runs = segments(x, y)
    assert [run[:, 0].tolist() for run in runs] == [[0, 1], [3, 4, 5], [8, 9]]
    assert runs[1][:, 1].tolist() == [4, 5, 6]
    assert segments(x, np.full(10, np.nan)) == []


def test_a_gap_breaks_the_drawn_polyline_into_pieces() -> None:
    x = np.arange(8.0)
    y = np.array([0, 1, 2, np.nan, 4, 5, np.nan, 7], dtype=float)
    svg = line_panel([Series(x, y, "candidate")], title="gap", x_label="s", y_label="mm")
    polylines = list(ET.fromstring(svg).iter(f"{SVG}polyline"))
    assert [int(p.attrib["data-points"]) for p in polylines] == [3, 2, 1]
    assert [len(_points(p)) for p in polylines] == [3, 2, 1]


def test_downsample_averages_buckets_and_keeps_whole_bucket_gaps() -> None:
    x = np.arange(1200.0)
    y = np.arange(1200.0) * 2.0
    y[10:12] = np.nan  # inside bucket 5 (frames 10, 11): that bucket is all missing
    y[20] = np.nan  # half of bucket 10: the other sample stands for it
    xs, ys = downsample(x, y, 600)
    assert len(xs) == len(ys) == 600
    assert xs[0] == 0.5 and ys[0] == 1.0  # mean of frames 0, 1
    assert math.isnan(ys[5])
    assert ys[10] == 42.0  # frame 21 alone
    assert ys[-1] == (1198 + 1199)  # mean of 2396 and 2398
    short_x, short_y = downsample(x[:600], y[:600], 600)
    assert short_x is not None and len(short_x) == 600 and np.array_equal(short_y, y[:600], True)


def test_downsample_of_an_uneven_length_has_at_most_the_limit() -> None:
    xs, ys = downsample(np.arange(1001.0), np.arange(1001.0), 600)
    assert len(xs) <= 600
    assert xs[-1] == 1000.0 and ys[-1] == 1000.0  # the last, short bucket


def test_ticks_are_round_and_inside_the_range() -> None:
    assert ticks(0.0, 1.0) == [0.0, 0.2, 0.4, 0.6, 0.8, 1.0]
    assert ticks(-23.0, 61.0) == [-20.0, 0.0, 20.0, 40.0, 60.0]
    assert ticks(0.1, 0.35) == [0.1, 0.15, 0.2, 0.25, 0.3, 0.35]
    assert ticks(3.0, 3.0) == [3.0]


def test_bars_carry_their_values_and_escape_their_labels() -> None:
    hostile = '<script>alert(1)</script>"&'
    svg = bar_chart(
        [
            Bar("LASI", 0.5, "0.5000", "LASI: r 0.5"),
            Bar(hostile, 0.123456789012345, "0.1235", f"{hostile}: r"),
            Bar("FLAT", None, "undefined", "FLAT: undefined"),
        ],
        title="r",
        domain=(0.0, 1.0),
        width=560.0,
        label_width=150.0,
        value_width=70.0,
    )
    assert "<script>" not in svg
    root = ET.fromstring(svg)  # well-formed: every label was escaped
    rects = {r.attrib["data-label"]: r for r in root.iter(f"{SVG}rect")}
    assert set(rects) == {"LASI", hostile, "FLAT"}
    assert rects["LASI"].attrib["data-value"] == "0.5"
    assert float(rects[hostile].attrib["data-value"]) == 0.123456789012345
    assert rects["FLAT"].attrib["data-value"] == "null"
    # The bar area runs from 150 to 490 px: 0.5 of it is 170 px wide, from 0 at 150 px.
    assert rects["LASI"].attrib["x"] == "150.0" and rects["LASI"].attrib["width"] == "170.0"
    assert rects["FLAT"].attrib["width"] == "0.0"
    assert rects[hostile].find(f"{SVG}title").text == f"{hostile}: r"  # type: ignore[union-attr]


def test_negative_bars_grow_left_of_zero() -> None:
    svg = bar_chart(
        [Bar("a", -0.5, "", ""), Bar("b", 1.0, "", "")], title="r", width=560.0, label_width=150.0
    )
    rects = list(ET.fromstring(svg).iter(f"{SVG}rect"))
    zero = 150.0 + 340.0 / 3  # domain -0.5..1 over 340 px
    assert float(rects[0].attrib["x"]) == pytest.approx(150.0, abs=0.05)
    assert float(rects[0].attrib["width"]) == pytest.approx(zero - 150.0, abs=0.06)
    assert float(rects[1].attrib["x"]) == pytest.approx(zero, abs=0.05)


def test_a_value_outside_the_domain_widens_it() -> None:
    svg = bar_chart([Bar("a", -0.5, "", ""), Bar("b", 0.5, "", "")], title="r", domain=(0.0, 1.0))
    rects = list(ET.fromstring(svg).iter(f"{SVG}rect"))
    assert float(rects[0].attrib["x"]) == 150.0  # -0.5 on the left edge of the bar area
    assert float(rects[1].attrib["x"]) + float(rects[1].attrib["width"]) < 490.0
