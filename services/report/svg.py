"""Hand-written SVG for the report: linear scales, gap-aware polylines, bars, small multiples.

Every builder returns markup as a string, with every piece of text from the
data escaped. Charts carry their data in attributes (``data-label``,
``data-value``, ``data-marker``, ``data-role``, ``data-axis``) so that a
reader, or a test, can check a drawing against the numbers it claims to show.

A scale maps its data range onto the plot area exactly (no padding, no
rounding to nice numbers): the smallest value sits on one edge of the plot
area and the largest on the other. Ticks are chosen inside that range.
"""

from __future__ import annotations

import html
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

# A polyline of more points than this is averaged down (see ``downsample``).
MAX_POINTS: Final = 600
_TICKS: Final = 4


def esc(text: object) -> str:
    """``text`` safe inside an element or a double- or single-quoted attribute."""
    return html.escape(str(text), quote=True)


def attrs(values: Mapping[str, object]) -> str:
    """``name="value"`` pairs, escaped, each preceded by a space."""
    return "".join(f' {name}="{esc(value)}"' for name, value in values.items())


def fmt(value: float) -> str:
    """A pixel coordinate: 0.1 px is below what a screen shows."""
    text = f"{value:.1f}"
    return "0.0" if text == "-0.0" else text


def data_number(value: float | None) -> str:
    """A number as a data attribute: the shortest text that reads back to the same double."""
    if value is None or not math.isfinite(value):
        return "null"
    return repr(float(value))


def number(value: object, digits: int) -> str:
    """A value as the page prints it; ``undefined`` for null."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return "undefined"
    text = f"{value:.{digits}f}"
    # -0.00 would suggest a sign the value's precision does not carry.
    return text[1:] if text.startswith("-") and float(text) == 0 else text


@dataclass(frozen=True, slots=True)
class Scale:
    """The linear map of the data range ``[d0, d1]`` onto the pixel range ``[r0, r1]``.

    ``r0`` may exceed ``r1`` (an SVG y axis grows downwards). A flat range
    (``d0 == d1``) maps every value to the middle of the pixel range.
    """

    d0: float
    d1: float
    r0: float
    r1: float

    def __call__(self, value: float) -> float:
        if self.d1 == self.d0:
            return (self.r0 + self.r1) / 2
        return self.r0 + (value - self.d0) * (self.r1 - self.r0) / (self.d1 - self.d0)

    def array(self, values: np.ndarray) -> np.ndarray:
        if self.d1 == self.d0:
            return np.full(np.shape(values), (self.r0 + self.r1) / 2)
        factor = (self.r1 - self.r0) / (self.d1 - self.d0)
        mapped: np.ndarray = self.r0 + (np.asarray(values, dtype=np.float64) - self.d0) * factor
        return mapped


def extent(arrays: Sequence[np.ndarray]) -> tuple[float, float] | None:
    """The smallest and largest finite value over ``arrays``; None when none is finite."""
    lows, highs = [], []
    for values in arrays:
        finite = np.asarray(values, dtype=np.float64)
        finite = finite[np.isfinite(finite)]
        if finite.size:
            lows.append(float(finite.min()))
            highs.append(float(finite.max()))
    if not lows:
        return None
    return min(lows), max(highs)


def ticks(d0: float, d1: float, count: int = _TICKS) -> list[float]:
    """Round values (1, 2 or 5 times a power of ten apart) inside ``[d0, d1]``."""
    span = d1 - d0
    if not (math.isfinite(span) and span > 0):
        return [d0] if math.isfinite(d0) else []
    power = 10.0 ** math.floor(math.log10(span / count))
    # The round step whose number of intervals comes closest to ``count``.
    step = min((m * power for m in (1.0, 2.0, 5.0, 10.0)), key=lambda s: abs(span / s - count))
    first = math.ceil(d0 / step - 1e-9)
    last = math.floor(d1 / step + 1e-9)
    # Rounding removes the float noise of k * step (0.30000000000000004).
    return [round(k * step, 12) for k in range(first, last + 1)]


def tick_label(value: float) -> str:
    return f"{value:.6g}"


def segments(x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
    """The runs of consecutive points where both ``x`` and ``y`` are finite, each ``(k, 2)``.

    A missing sample (NaN) ends a run: a polyline drawn through a gap would
    show positions that were never recorded.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    present = np.isfinite(x) & np.isfinite(y)
    if not present.any():
        return []
    # Starts and ends of the runs of True, as indices into the padded edges.
    edges = np.diff(np.concatenate(([0], present.astype(np.int8), [0])))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    return [np.column_stack((x[a:b], y[a:b])) for a, b in zip(starts, stops, strict=True)]


def downsample(
    x: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """At most ``max_points`` points: consecutive buckets of equal size, each its mean.

    A bucket's y is the mean of its finite samples, NaN when it has none, so a
    gap survives when it covers a whole bucket; a shorter one is below what a
    chart of ``max_points`` points across can show. Its x is the mean of
    the bucket's x. Fewer points than ``max_points`` are returned unchanged.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(y)
    if n <= max_points:
        return x, y
    size = math.ceil(n / max_points)
    starts = np.arange(0, n, size)
    lengths = np.diff(np.append(starts, n))
    present = np.isfinite(y)
    totals = np.add.reduceat(np.where(present, y, 0.0), starts)
    counts = np.add.reduceat(present.astype(np.int64), starts)
    with np.errstate(invalid="ignore", divide="ignore"):
        y_out = np.where(counts > 0, totals / np.maximum(counts, 1), np.nan)
    x_out = np.add.reduceat(x, starts) / lengths
    return x_out, y_out


@dataclass(frozen=True, slots=True)
class Series:
    """One curve: ``y`` against ``x`` (equal lengths, NaN = missing), drawn with ``css_class``."""

    x: np.ndarray
    y: np.ndarray
    css_class: str
    data: Mapping[str, str] = field(default_factory=dict)  # data-* attributes of each polyline


@dataclass(frozen=True, slots=True)
class Frame:
    """A panel's size and its plot area inside it (pixels)."""

    width: float = 370.0
    height: float = 170.0
    left: float = 52.0
    right: float = 10.0
    top: float = 22.0
    bottom: float = 30.0

    @property
    def x0(self) -> float:
        return self.left

    @property
    def x1(self) -> float:
        return self.width - self.right

    @property
    def y0(self) -> float:  # the bottom edge of the plot area (SVG y grows downwards)
        return self.height - self.bottom

    @property
    def y1(self) -> float:
        return self.top


def line_panel(
    series: Sequence[Series],
    *,
    title: str,
    x_label: str,
    y_label: str,
    x_domain: tuple[float, float] | None = None,
    frame: Frame = Frame(),  # frozen: one shared default is safe
    max_points: int = MAX_POINTS,
) -> str:
    """An SVG of the series over shared axes; each gap-free run is one ``<polyline>``.

    The x range is ``x_domain`` (points outside it are dropped) or the range
    of every series' x; the y range is that of the finite y values drawn.
    """
    prepared = []
    for s in series:
        x, y = np.asarray(s.x, dtype=np.float64), np.asarray(s.y, dtype=np.float64)
        if x_domain is not None:
            inside = (x >= x_domain[0]) & (x <= x_domain[1])
            x, y = x[inside], y[inside]
        prepared.append((s, *downsample(x, y, max_points)))
    xs = x_domain or extent([x for _, x, y in prepared if np.isfinite(y).any()])
    ys = extent([y for _, _, y in prepared])
    head = (
        f'<svg xmlns="http://www.w3.org/2000/svg" class="panel" role="img"'
        f' viewBox="0 0 {fmt(frame.width)} {fmt(frame.height)}"'
        f' width="{fmt(frame.width)}" height="{fmt(frame.height)}"{attrs({"aria-label": title})}>'
        f"<title>{esc(title)}</title>"
        f'<text class="panel-title" x="{fmt(frame.x0)}" y="14">{esc(title)}</text>'
        f'<rect class="plot" x="{fmt(frame.x0)}" y="{fmt(frame.y1)}"'
        f' width="{fmt(frame.x1 - frame.x0)}" height="{fmt(frame.y0 - frame.y1)}"/>'
    )
    if xs is None or ys is None:
        middle_y = (frame.y0 + frame.y1) / 2
        return (
            f'{head}<text class="empty" x="{fmt((frame.x0 + frame.x1) / 2)}"'
            f' y="{fmt(middle_y)}" text-anchor="middle">no samples</text></svg>'
        )
    x_scale = Scale(xs[0], xs[1], frame.x0, frame.x1)
    y_scale = Scale(ys[0], ys[1], frame.y0, frame.y1)
    parts = [head, _axes(x_scale, y_scale, frame, x_label, y_label)]
    for s, x, y in prepared:
        for run in segments(x, y):
            points = " ".join(
                f"{fmt(px)},{fmt(py)}"
                for px, py in zip(x_scale.array(run[:, 0]), y_scale.array(run[:, 1]), strict=True)
            )
            parts.append(
                f'<polyline class="{esc(s.css_class)}"{attrs(s.data)}'
                f' data-points="{len(run)}" points="{points}"/>'
            )
    parts.append("</svg>")
    return "".join(parts)


def _axes(x_scale: Scale, y_scale: Scale, frame: Frame, x_label: str, y_label: str) -> str:
    parts = []
    for value in ticks(x_scale.d0, x_scale.d1):
        px = fmt(x_scale(value))
        parts.append(
            f'<line class="grid" x1="{px}" x2="{px}" y1="{fmt(frame.y1)}" y2="{fmt(frame.y0)}"/>'
            f'<text class="tick" x="{px}" y="{fmt(frame.y0 + 12)}" text-anchor="middle">'
            f"{esc(tick_label(value))}</text>"
        )
    for value in ticks(y_scale.d0, y_scale.d1):
        py = fmt(y_scale(value))
        parts.append(
            f'<line class="grid" x1="{fmt(frame.x0)}" x2="{fmt(frame.x1)}" y1="{py}" y2="{py}"/>'
            f'<text class="tick" x="{fmt(frame.x0 - 4)}" y="{py}" text-anchor="end"'
            f' dominant-baseline="middle">{esc(tick_label(value))}</text>'
        )
    parts.append(
        f'<text class="axis-label" x="{fmt(frame.x1)}" y="{fmt(frame.height - 4)}"'
        f' text-anchor="end">{esc(x_label)}</text>'
        f'<text class="axis-label" x="{fmt(frame.x0 + 4)}" y="{fmt(frame.y1 + 10)}">'
        f"{esc(y_label)}</text>"
    )
    return "".join(parts)


@dataclass(frozen=True, slots=True)
class Bar:
    """One row of a bar chart: ``value`` drawn, ``text`` printed beside it and in the tooltip."""

    label: str
    value: float | None  # None: undefined, drawn as an empty row that says so
    text: str
    tooltip: str
    data: Mapping[str, str] = field(default_factory=dict)  # more data-* attributes of the rect
    css_class: str = "bar"


def bar_chart(
    bars: Sequence[Bar],
    *,
    title: str,
    domain: tuple[float, float] | None = None,
    width: float = 560.0,
    label_width: float = 150.0,
    row_height: float = 16.0,
    value_width: float = 70.0,
) -> str:
    """Horizontal bars from 0 to each value, one row per bar in the given order.

    The value range is ``domain`` widened to take in 0 (each bar starts at 0)
    and every value. Each bar is a ``<rect>`` with ``data-label``
    and ``data-value`` (the value's shortest round-trip text, ``null`` when
    undefined) and a ``<title>`` tooltip.
    """
    top, bottom = 26.0, 22.0
    height = top + row_height * max(len(bars), 1) + bottom
    x0, x1 = label_width, width - value_width
    values = [b.value for b in bars if b.value is not None and math.isfinite(b.value)]
    low, high = domain or (0.0, 0.0)
    # A value outside ``domain`` widens it rather than leaving the chart.
    low, high = min([low, 0.0, *values]), max([high, 0.0, *values])
    if low == high:
        high = low + 1.0
    scale = Scale(low, high, x0, x1)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="bars" role="img"'
        f' viewBox="0 0 {fmt(width)} {fmt(height)}" width="{fmt(width)}"'
        f' height="{fmt(height)}"{attrs({"aria-label": title})}>'
        f"<title>{esc(title)}</title>"
        f'<text class="panel-title" x="0" y="14">{esc(title)}</text>'
    ]
    for value in ticks(low, high):
        px = fmt(scale(value))
        parts.append(
            f'<line class="grid" x1="{px}" x2="{px}" y1="{fmt(top)}"'
            f' y2="{fmt(height - bottom)}"/><text class="tick" x="{px}"'
            f' y="{fmt(height - bottom + 12)}" text-anchor="middle">{esc(tick_label(value))}</text>'
        )
    zero = scale(0.0)
    for row, bar in enumerate(bars):
        y = top + row * row_height
        middle = fmt(y + row_height / 2)
        defined = bar.value is not None and math.isfinite(bar.value)
        end = scale(bar.value) if defined and bar.value is not None else zero
        rect = {
            "class": bar.css_class,
            "x": fmt(min(zero, end)),
            "y": fmt(y + 2),
            "width": fmt(abs(end - zero)),
            "height": fmt(row_height - 4),
            "data-label": bar.label,
            "data-value": data_number(bar.value),
            **bar.data,
        }
        parts.append(
            f'<text class="bar-label" x="{fmt(x0 - 6)}" y="{middle}" text-anchor="end"'
            f' dominant-baseline="middle">{esc(bar.label)}</text>'
            f"<rect{attrs(rect)}><title>{esc(bar.tooltip)}</title></rect>"
            f'<text class="bar-value" x="{fmt(max(zero, end) + 4)}" y="{middle}"'
            f' dominant-baseline="middle">{esc(bar.text)}</text>'
        )
    parts.append(
        f'<line class="zero" x1="{fmt(zero)}" x2="{fmt(zero)}" y1="{fmt(top)}"'
        f' y2="{fmt(height - bottom)}"/></svg>'
    )
    return "".join(parts)
