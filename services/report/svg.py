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

import dataclasses
import html
import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np

from services.report.text import (
    Anchor,
    Baseline,
    Box,
    fit_text,
    style_of,
    text_box,
    text_width,
)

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


def text(
    x: float,
    y: float,
    content: str,
    css_class: str = "",
    *,
    anchor: Anchor = "start",
    baseline: Baseline = "alphabetic",
    data: Mapping[str, str] | None = None,
) -> str:
    """A ``<text>`` element, escaped; its font is ``style_of(css_class)``."""
    values: dict[str, object] = {"x": fmt(x), "y": fmt(y)}
    if css_class:
        values["class"] = css_class
    if anchor != "start":
        values["text-anchor"] = anchor
    if baseline != "alphabetic":
        values["dominant-baseline"] = baseline
    return f"<text{attrs({**values, **(data or {})})}>{esc(content)}</text>"


def box_of(
    x: float,
    y: float,
    content: str,
    css_class: str = "",
    *,
    anchor: Anchor = "start",
    baseline: Baseline = "alphabetic",
) -> Box:
    """Where ``text(x, y, content, css_class, ...)`` lands."""
    style = style_of(css_class)
    return text_box(x, y, content, style.font_px, anchor=anchor, baseline=baseline, bold=style.bold)


@dataclass(frozen=True, slots=True)
class Frame:
    """A panel's size and its plot area inside it (pixels).

    Above the plot area sit the title (baseline 14) and, over the column of y
    tick labels, the y axis' unit; below it the x tick labels and, under them
    at the right, the x axis' label. Nothing but the data is drawn inside.
    """

    width: float = 370.0
    height: float = 190.0
    left: float = 52.0
    right: float = 16.0
    top: float = 38.0
    bottom: float = 34.0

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

    @property
    def plot(self) -> Box:
        return Box(self.x0, self.y1, self.x1, self.y0)


TITLE_BASELINE: Final = 14.0
_TICK_GAP: Final = 5.0  # between a y tick label and the plot area
_X_TICK_DROP: Final = 15.0  # the x tick labels' baseline below the plot area
_UNIT_RISE: Final = 10.0  # the y unit's baseline above the plot area
X_LABEL_DROP: Final = 29.0  # the x axis label's baseline below the plot area (under the ticks)


def fitted(
    frame: Frame,
    x_ticks: Sequence[float],
    y_ticks: Sequence[float],
    y_label: str,
    y_format: Callable[[float], str] = tick_label,
) -> Frame:
    """``frame`` with its left and right margins widened where the tick labels (the y ones
    written by ``y_format``) or the y unit would not fit (the plot area shrinks, never grows)."""
    widest = max(
        [box_of(0.0, 0.0, label, "tick").x1 for label in (y_format(v) for v in y_ticks)]
        + [box_of(0.0, 0.0, y_label, "axis-label").x1],
    )
    left = max(frame.left, widest + _TICK_GAP + 3.0)
    right = frame.right
    if x_ticks:
        half = box_of(0.0, 0.0, tick_label(x_ticks[-1]), "tick", anchor="middle").x1
        right = max(right, half + 2.0)
    return dataclasses.replace(frame, left=left, right=right)


def thinned(values: Sequence[float], scale: Scale, y: float) -> list[float]:
    """Every other tick dropped until the x tick labels along ``y`` stand apart (4 px)."""
    kept = list(values)
    while len(kept) > 2:
        boxes = [box_of(scale(v), y, tick_label(v), "tick", anchor="middle") for v in kept]
        if all(a.x1 + 4.0 <= b.x0 for a, b in itertools.pairwise(boxes)):
            break
        kept = kept[::2]
    return kept


def title_text(frame: Frame, title: str) -> str:
    """The panel's title over the plot area, moved left or shortened to stay in the panel."""
    room = frame.width - frame.x0 - 2.0
    style = style_of("panel-title")
    if text_width(title, style.font_px, bold=True) <= room:
        return text(frame.x0, TITLE_BASELINE, title, "panel-title")
    shown = fit_text(title, frame.width - 4.0, style.font_px, bold=True)
    return text(2.0, TITLE_BASELINE, shown, "panel-title")


def panel_head(frame: Frame, title: str, css_class: str = "panel") -> str:
    """The ``<svg>`` start tag, its title and tooltip, and the plot area's rectangle."""
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" class="{esc(css_class)}" role="img"'
        f' viewBox="0 0 {fmt(frame.width)} {fmt(frame.height)}"'
        f' width="{fmt(frame.width)}" height="{fmt(frame.height)}"{attrs({"aria-label": title})}>'
        f"<title>{esc(title)}</title>"
        + title_text(frame, title)
        + f'<rect class="plot" x="{fmt(frame.x0)}" y="{fmt(frame.y1)}"'
        f' width="{fmt(frame.x1 - frame.x0)}" height="{fmt(frame.y0 - frame.y1)}"/>'
    )


def polylines(series: Series, x: np.ndarray, y: np.ndarray, x_scale: Scale, y_scale: Scale) -> str:
    """One ``<polyline>`` per gap-free run of the series' points."""
    parts = []
    for run in segments(x, y):
        points = " ".join(
            f"{fmt(px)},{fmt(py)}"
            for px, py in zip(x_scale.array(run[:, 0]), y_scale.array(run[:, 1]), strict=True)
        )
        parts.append(
            f'<polyline class="{esc(series.css_class)}"{attrs(series.data)}'
            f' data-points="{len(run)}" points="{points}"/>'
        )
    return "".join(parts)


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
    if xs is None or ys is None:
        middle_y = (frame.y0 + frame.y1) / 2
        return (
            panel_head(frame, title)
            + text((frame.x0 + frame.x1) / 2, middle_y, "no samples", "empty", anchor="middle")
            + "</svg>"
        )
    frame = fitted(frame, ticks(*xs), ticks(*ys), y_label)
    x_scale = Scale(xs[0], xs[1], frame.x0, frame.x1)
    y_scale = Scale(ys[0], ys[1], frame.y0, frame.y1)
    parts = [panel_head(frame, title), axes(x_scale, y_scale, frame, x_label, y_label)]
    for s, x, y in prepared:
        parts.append(polylines(s, x, y, x_scale, y_scale))
    parts.append("</svg>")
    return "".join(parts)


def axes(
    x_scale: Scale,
    y_scale: Scale,
    frame: Frame,
    x_label: str,
    y_label: str,
    y_format: Callable[[float], str] = tick_label,
) -> str:
    """Grid lines and tick labels of both axes, and each axis' label, all outside the plot;
    ``y_format`` writes a y tick's label from its value on ``y_scale``."""
    parts = []
    tick_y = frame.y0 + _X_TICK_DROP
    for value in thinned(ticks(x_scale.d0, x_scale.d1), x_scale, tick_y):
        px = x_scale(value)
        parts.append(
            f'<line class="grid" x1="{fmt(px)}" x2="{fmt(px)}" y1="{fmt(frame.y1)}"'
            f' y2="{fmt(frame.y0)}"/>'
            + text(px, tick_y, tick_label(value), "tick", anchor="middle")
        )
    for value in ticks(y_scale.d0, y_scale.d1):
        py = y_scale(value)
        parts.append(
            f'<line class="grid" x1="{fmt(frame.x0)}" x2="{fmt(frame.x1)}" y1="{fmt(py)}"'
            f' y2="{fmt(py)}"/>'
            + text(frame.x0 - _TICK_GAP, py, y_format(value), "tick", anchor="end",
                   baseline="middle")
        )  # fmt: skip
    parts.append(
        text(frame.x1, frame.y0 + X_LABEL_DROP, x_label, "axis-label", anchor="end")
        + text(frame.x0 - _TICK_GAP, frame.y1 - _UNIT_RISE, y_label, "axis-label", anchor="end")
    )
    return "".join(parts)
