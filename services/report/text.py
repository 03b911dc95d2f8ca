"""How much room a chart's text takes: widths and boxes, estimated before any browser sees it.

The charts are laid out in Python (no script runs in the page), so label
columns, margins and legends are sized from these estimates. The widths are
DejaVu Sans's advance widths in em (measured in Chromium); DejaVu Sans is
where the page's font stack (``services.report.style``) ends on a Linux
without other fonts, and the wider of the usual system sans-serifs, so a
layout that fits it fits the others. A character not in the table counts as
1 em (CJK and symbols: wide rather than clipped). The vertical extents are
the font's ascent (0.93 em) and descent (0.24 em), the box a browser's
``getBBox`` gives a text element.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

Anchor = Literal["start", "middle", "end"]
Baseline = Literal["alphabetic", "middle"]

# Advance widths of DejaVu Sans Book, in em, grouped by width.
_GROUPS: Final = {
    0.278: "'ijl",
    0.295: "IJ",
    0.318: " ,.·",
    0.337: "/:;\\|",
    0.352: "f",
    0.361: "-",
    0.39: "()[]",
    0.392: "t",
    0.401: "!²",
    0.411: "r",
    0.46: '"',
    0.5: "*_`–°",
    0.521: "s",
    0.525: "z",
    0.531: "?",
    0.55: "c",
    0.557: "L",
    0.575: "F",
    0.579: "k",
    0.592: "vxy",
    0.603: "P",
    0.611: "TY",
    0.615: "aeo",
    0.632: "E",
    0.636: "hnuSbdgpq$0123456789{}µ",
    0.659: "α",
    0.686: "AVXZBK",
    0.698: "RC",
    0.732: "U",
    0.752: "NH",
    0.787: "DGOQ&",
    0.818: "w",
    0.838: "#+<=>^~−±×≤≥",
    0.863: "M",
    0.95: "%",
    0.974: "m",
    0.989: "W",
    1.0: "@—…",
}
_WIDTH_EM: Final = {char: width for width, chars in _GROUPS.items() for char in chars}
# DejaVu Sans Bold (font-weight 600 falls on it) is at most about 1.26 times as
# wide per character, 1.12 on average over letters and digits.
_BOLD: Final = 1.2
ASCENT_EM: Final = 0.93
DESCENT_EM: Final = 0.24
# dominant-baseline="middle" puts the text's centre (half its x-height, 0.27 em)
# on y: the box then runs from 0.66 em above to 0.51 em below.
_MIDDLE_SHIFT_EM: Final = 0.27


def text_width(text: str, font_px: float, *, bold: bool = False) -> float:
    """The advance width of ``text`` in pixels at ``font_px``."""
    em = sum(_WIDTH_EM.get(char, 1.0) for char in text)
    return em * font_px * (_BOLD if bold else 1.0)


@dataclass(frozen=True, slots=True)
class Box:
    """An axis-aligned rectangle in the SVG's user units (y grows downwards)."""

    x0: float
    y0: float
    x1: float
    y1: float

    def overlaps(self, other: Box) -> bool:
        """True when the two share more than an edge."""
        return (
            self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1
        )

    def inside(self, other: Box) -> bool:
        return (
            self.x0 >= other.x0
            and self.x1 <= other.x1
            and self.y0 >= other.y0
            and self.y1 <= other.y1
        )


def text_box(
    x: float,
    y: float,
    text: str,
    font_px: float,
    *,
    anchor: Anchor = "start",
    baseline: Baseline = "alphabetic",
    bold: bool = False,
) -> Box:
    """The box a text element at (``x``, ``y``) takes, as the SVG attributes place it."""
    width = text_width(text, font_px, bold=bold)
    left = x if anchor == "start" else x - width / 2 if anchor == "middle" else x - width
    base = y + _MIDDLE_SHIFT_EM * font_px if baseline == "middle" else y
    return Box(left, base - ASCENT_EM * font_px, left + width, base + DESCENT_EM * font_px)


@dataclass(frozen=True, slots=True)
class TextStyle:
    font_px: float
    bold: bool = False


# The charts' text classes and their fonts: the stylesheet is written from this
# table (``services.report.style``), so the layout's estimates and the page agree.
TEXT_STYLES: Final = {
    "": TextStyle(11.0),
    "panel-title": TextStyle(12.0, bold=True),
    "tick": TextStyle(10.0),
    "axis-label": TextStyle(10.0),
    "empty": TextStyle(10.0),
    "peak-label": TextStyle(10.0),
    "legend": TextStyle(11.0),
}


def style_of(css_class: str) -> TextStyle:
    """The font of a text element of ``css_class`` (its first class with a style of its own)."""
    for name in css_class.split():
        if name in TEXT_STYLES:
            return TEXT_STYLES[name]
    return TEXT_STYLES[""]


def fit_text(text: str, max_px: float, font_px: float, *, bold: bool = False) -> str:
    """``text``, or as much of it as fits in ``max_px`` followed by an ellipsis."""
    if text_width(text, font_px, bold=bold) <= max_px:
        return text
    kept = text
    while kept and text_width(kept + "…", font_px, bold=bold) > max_px:
        kept = kept[:-1]
    return kept + "…"
