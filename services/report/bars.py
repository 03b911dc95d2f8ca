"""Horizontal bar charts, on a linear scale or on the scale that separates r near 1.

Per-marker and per-cycle r of similar movements all lie above 0.99: on a 0-1
scale their bars look the same. ``DissimilarityScale`` draws 1 - r on a log
scale instead, so 0.999 and 0.99 are a decade apart, and labels its ticks with
r. Each bar is a ``<rect>`` with ``data-label`` and ``data-value`` (the value
itself, not its drawn length) and a ``<title>`` tooltip. The label and value
columns are as wide as their longest text (``services.report.text``), so
nothing is clipped; a label wider than the column's limit is shortened with
an ellipsis (the tooltip and ``data-label`` keep it whole).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Final, Protocol

from services.report.svg import (
    Scale,
    attrs,
    box_of,
    data_number,
    esc,
    fmt,
    text,
    tick_label,
    ticks,
)
from services.report.text import fit_text, style_of, text_width

_TOP: Final = 26.0
_LABEL_GAP: Final = 6.0  # between a row's label and the bar area
_VALUE_GAP: Final = 4.0  # between a bar's end and its value
_MAX_LABEL_WIDTH: Final = 240.0


class BarScale(Protocol):
    """Where a value lies along the bar area, 0 (left edge) to 1 (right edge)."""

    @property
    def base(self) -> float:
        """Where every bar starts."""
        ...

    @property
    def caption(self) -> str:
        """What the axis shows, printed under its ticks ("" for nothing)."""
        ...

    def unit(self, value: float) -> float: ...

    def ticks(self) -> list[tuple[float, str]]:
        """(position, label) of each tick."""
        ...


@dataclass(frozen=True, slots=True)
class LinearScale:
    """``[low, high]`` linearly; bars start at 0 (inside the range)."""

    low: float
    high: float
    caption: str = ""

    @classmethod
    def over(
        cls, values: Sequence[float], domain: tuple[float, float] | None = None, caption: str = ""
    ) -> LinearScale:
        """``domain`` widened to take in 0 (each bar starts at 0) and every value."""
        low, high = domain or (0.0, 0.0)
        low, high = min([low, 0.0, *values]), max([high, 0.0, *values])
        return cls(low, high if high > low else low + 1.0, caption)

    @property
    def base(self) -> float:
        return self.unit(0.0)

    def unit(self, value: float) -> float:
        return (value - self.low) / (self.high - self.low)

    def ticks(self) -> list[tuple[float, str]]:
        return [(self.unit(v), tick_label(v)) for v in ticks(self.low, self.high)]


# r above 1 - 1e-6 draws no bar: a difference a millionth of the variance is not one.
FLOOR_EXPONENT: Final = -6
_LOG2: Final = math.log10(2.0)  # 1 - r at r = -1, the largest there is
_ROUNDING: Final = 1e-9


@dataclass(frozen=True, slots=True)
class DissimilarityScale:
    """Pearson r drawn as 1 - r on a log10 scale: a bar's length is log10(1 - r) from the
    floor 10^``low`` (bars start there; 1 - r below it draws none) to 10^``high``.

    The range runs from the decade below the smallest 1 - r (never below
    10^``FLOOR_EXPONENT``) to the decade above the largest, capped at 2 (r = -1).
    """

    low: int
    high: float

    @classmethod
    def over(cls, values: Sequence[float]) -> DissimilarityScale:
        gaps = [1.0 - v for v in values if math.isfinite(v) and 1.0 - v > 0.0]
        if not gaps:
            return cls(FLOOR_EXPONENT, FLOOR_EXPONENT + 1.0)
        # 1 - 0.9999 is 9.9999999999989e-05 in doubles: its decade is still -4.
        low = max(FLOOR_EXPONENT, math.floor(math.log10(min(gaps)) + _ROUNDING))
        high = min(float(math.ceil(math.log10(max(gaps)) - _ROUNDING)), _LOG2)
        return cls(low, high if high > low else low + 1.0)

    @property
    def base(self) -> float:
        return 0.0

    @property
    def caption(self) -> str:
        return "1 − r, log scale (ticks give r): the longer the bar, the less similar"

    def unit(self, value: float) -> float:
        gap = 1.0 - value
        if not gap > 10.0**self.low:
            return 0.0
        return (min(math.log10(gap), self.high) - self.low) / (self.high - self.low)

    def ticks(self) -> list[tuple[float, str]]:
        found = []
        for exponent in range(self.low, math.floor(self.high) + 1):
            r = "0" if exponent == 0 else f"{1.0 - 10.0**exponent:.{-exponent}f}"
            found.append(((exponent - self.low) / (self.high - self.low), r))
        if self.high == _LOG2:
            found.append((1.0, "−1"))
        return found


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
    scale: BarScale | None = None,
    width: float = 560.0,
    label_width: float | None = None,
    row_height: float = 16.0,
    value_width: float | None = None,
) -> str:
    """Horizontal bars from the scale's base to each value, one row per bar in order.

    ``scale`` None: linear over ``domain`` widened to take in 0 and every
    value. ``label_width`` and ``value_width`` None: as wide as the longest
    label (at least 150, at most 240 px) and value text (at least 70 px).
    """
    values = [b.value for b in bars if b.value is not None and math.isfinite(b.value)]
    axis: BarScale = scale if scale is not None else LinearScale.over(values, domain)
    font = style_of("bar-label").font_px
    if label_width is None:
        widest = max([text_width(b.label, font) for b in bars] + [0.0])
        label_width = min(max(150.0, widest + _LABEL_GAP + 4.0), _MAX_LABEL_WIDTH)
    if value_width is None:
        widest = max([text_width(b.text, font) for b in bars] + [0.0])
        value_width = max(70.0, widest + _VALUE_GAP + 4.0)
    caption = axis.caption
    bottom = 34.0 if caption else 22.0
    end = _TOP + row_height * max(len(bars), 1)
    height = end + bottom
    x0, x1 = label_width, width - value_width
    pixels = Scale(0.0, 1.0, x0, x1)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="bars" role="img"'
        f' viewBox="0 0 {fmt(width)} {fmt(height)}" width="{fmt(width)}"'
        f' height="{fmt(height)}"{attrs({"aria-label": title})}>'
        f"<title>{esc(title)}</title>"
        + text(0.0, 14.0, fit_text(title, width - 2.0, 12.0, bold=True), "panel-title")
    ]
    tick_y = end + 12.0
    for position, label in _spaced(axis.ticks(), pixels, tick_y, x1 + value_width):
        px = fmt(pixels(position))
        parts.append(
            f'<line class="grid" x1="{px}" x2="{px}" y1="{fmt(_TOP)}" y2="{fmt(end)}"/>'
            + text(pixels(position), tick_y, label, "tick", anchor="middle")
        )
    if caption:
        parts.append(text(x0, end + 27.0, caption, "axis-label"))
    zero = pixels(axis.base)
    label_room = label_width - _LABEL_GAP - 2.0
    for row, bar in enumerate(bars):
        y = _TOP + row * row_height
        middle = y + row_height / 2
        defined = bar.value is not None and math.isfinite(bar.value)
        stop = pixels(axis.unit(bar.value)) if defined and bar.value is not None else zero
        rect = {
            "class": bar.css_class,
            "x": fmt(min(zero, stop)),
            "y": fmt(y + 2),
            "width": fmt(abs(stop - zero)),
            "height": fmt(row_height - 4),
            "data-label": bar.label,
            "data-value": data_number(bar.value),
            **bar.data,
        }
        parts.append(
            text(x0 - _LABEL_GAP, middle, fit_text(bar.label, label_room, font), "bar-label",
                 anchor="end", baseline="middle")
            + f"<rect{attrs(rect)}><title>{esc(bar.tooltip)}</title></rect>"
            + text(max(zero, stop) + _VALUE_GAP, middle, bar.text, "bar-value", baseline="middle")
        )  # fmt: skip
    parts.append(
        f'<line class="zero" x1="{fmt(zero)}" x2="{fmt(zero)}" y1="{fmt(_TOP)}"'
        f' y2="{fmt(end)}"/></svg>'
    )
    return "".join(parts)


def _spaced(
    found: list[tuple[float, str]], pixels: Scale, y: float, right: float
) -> list[tuple[float, str]]:
    """The ticks whose labels stand apart (every other dropped until they do) and inside
    the chart's left and right edges."""

    def box(tick: tuple[float, str]) -> tuple[float, float]:
        b = box_of(pixels(tick[0]), y, tick[1], "tick", anchor="middle")
        return b.x0, b.x1

    kept = [t for t in found if box(t)[0] >= 0.0 and box(t)[1] <= right]
    while len(kept) > 2 and any(box(a)[1] + 4.0 > box(b)[0] for a, b in itertools.pairwise(kept)):
        kept = kept[::2]
    return kept
