"""The report's rowing section: the coach's numbers side by side, the sequence, the strokes.

Three parts, each carrying its numbers in data attributes (``data-role``,
``data-quantity``, ``data-value``, ``data-part``) as the rest of the page does:

* a table of stroke rate, drive:recovery ratio and the other means (with SD)
  of the reference and the candidate, and the candidate minus the reference;
* the sequence as a timeline per recording: the drive from catch (0 %) to
  finish (100 %), with the instants at which legs, trunk and arms peak;
* per-stroke consistency: the coefficients of variation, and each stroke's
  length and drive time drawn stroke by stroke (from the curves, when stored).
"""

from __future__ import annotations

from typing import Final

import numpy as np

from services.report.svg import Series, attrs, data_number, esc, fmt, line_panel, number
from services.results.curves import Curves
from services.results.model import MeanSD, RowingResult, RowingStrokes, StrokeSequence

ROLES: Final = ("reference", "candidate")
PARTS: Final = (("legs_pct", "legs"), ("trunk_pct", "trunk"), ("arms_pct", "arms"))
# (field, name, unit, digits): the means compared side by side, stroke rate and ratio first.
_QUANTITIES: Final = (
    ("stroke_rate_spm", "Stroke rate", "strokes/min", 2),
    ("drive_recovery_ratio", "Drive : recovery", "drive time / recovery time", 3),
    ("drive_s", "Drive time", "s", 3),
    ("recovery_s", "Recovery time", "s", 3),
    ("stroke_length_mm", "Stroke length", "mm", 1),
    ("handle_peak_speed_m_s", "Handle peak speed", "m/s", 2),
)
_WIDTH, _HEIGHT, _LEFT, _RIGHT = 520.0, 84.0, 24.0, 496.0


def rowing_section(rowing: RowingResult, curves: Curves | None) -> str:
    """The whole section (``<section data-section="rowing">``)."""
    return (
        '<section data-section="rowing"><h2>Rowing</h2>'
        + _handles(rowing)
        + _side_by_side(rowing)
        + _sequences(rowing)
        + _consistency(rowing, curves)
        + "</section>"
    )


def _handles(rowing: RowingResult) -> str:
    parts = []
    for role in ROLES:
        side: RowingStrokes = getattr(rowing, role)
        parts.append(
            f"the {role} {esc(side.strokes)} from its marker <code>{esc(side.handle)}</code> "
            f"(catch told by the {esc(side.catch_side)})"
        )
    return f"<p>Strokes, catch to catch: {'; '.join(parts)}. Each stroke is one compared cycle.</p>"


def _cell(role: str, quantity: str, value: float | None, digits: int) -> str:
    return (
        f'<td class="num"{attrs({"data-role": role, "data-quantity": quantity})}'
        f' data-value="{data_number(value)}">{number(value, digits)}</td>'
    )


def _side_by_side(rowing: RowingResult) -> str:
    rows = []
    diff = rowing.difference
    for key, name, unit, digits in _QUANTITIES:
        ref: MeanSD = getattr(rowing.reference, key)
        cand: MeanSD = getattr(rowing.candidate, key)
        rows.append(
            f'<tr data-quantity="{esc(key)}"><th scope="row">{esc(name)}</th>'
            + _cell("reference", key, ref.mean, digits)
            + f'<td class="num muted">± {number(ref.sd, digits)}</td>'
            + _cell("candidate", key, cand.mean, digits)
            + f'<td class="num muted">± {number(cand.sd, digits)}</td>'
            + _cell("difference", key, getattr(diff, key), digits)
            + f"<td>{esc(unit)}</td></tr>"
        )
    return (
        '<table class="indicators" data-chart="rowing-summary"><thead><tr><th>mean over '
        "strokes</th><th>reference</th><th>SD</th><th>candidate</th><th>SD</th>"
        "<th>candidate &minus; reference</th><th>unit</th></tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table>"
    )


def _timeline(role: str, sequence: StrokeSequence) -> str:
    """One recording's drive, catch to finish, with the peak of each part on it."""
    y = 50.0

    def at(pct: float) -> float:
        return _LEFT + (_RIGHT - _LEFT) * min(max(pct, 0.0), 100.0) / 100.0

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="panel timeline" role="img"'
        f' viewBox="0 0 {fmt(_WIDTH)} {fmt(_HEIGHT)}" width="{fmt(_WIDTH)}"'
        f' height="{fmt(_HEIGHT)}"{attrs({"aria-label": f"{role}: sequence in the drive"})}>'
        f"<title>{esc(role)}: when legs, trunk and arms peak in the drive</title>"
        f'<line class="{esc(role)}" x1="{fmt(_LEFT)}" y1="{fmt(y)}" x2="{fmt(_RIGHT)}"'
        f' y2="{fmt(y)}"/>'
        f'<text class="tick" x="{fmt(_LEFT)}" y="{fmt(y + 26)}" text-anchor="start">catch 0 %'
        f"</text>"
        f'<text class="tick" x="{fmt(_RIGHT)}" y="{fmt(y + 26)}" text-anchor="end">'
        f"finish 100 %</text>"
    ]
    for row, (key, name) in enumerate(PARTS):
        pct = getattr(sequence, key)
        data = {"data-part": name, "data-role": role}
        if pct is None:
            parts.append(
                f'<text class="empty"{attrs(data)} data-pct="null" x="{fmt(_RIGHT + 4)}"'
                f' y="{fmt(14 + 11 * row)}" text-anchor="end">{esc(name)}: not measured</text>'
            )
            continue
        x = at(pct)
        parts.append(
            f'<circle class="peak {esc(name)}"{attrs(data)} data-pct="{data_number(pct)}"'
            f' cx="{fmt(x)}" cy="{fmt(y)}" r="6"/>'
            f'<text class="peak-label" x="{fmt(x)}" y="{fmt(y - 12 - 11 * row)}"'
            f' text-anchor="middle">{esc(name)} {number(pct, 1)} %</text>'
        )
    parts.append("</svg>")
    return "".join(parts)


def _sequences(rowing: RowingResult) -> str:
    figures = "".join(
        f'<figure data-chart="rowing-sequence" data-role="{role}">'
        f"{_timeline(role, getattr(rowing, role).sequence)}"
        f"<figcaption>{esc(role.capitalize())}</figcaption></figure>"
        for role in ROLES
    )
    return (
        "<h3>Sequence in the drive</h3>"
        '<p class="muted">When each part\'s speed along the drive axis peaks, in % of the '
        "drive (means over strokes): legs from the seat (or hips), trunk from shoulders "
        "minus hips, arms from the handle minus shoulders.</p>"
        f'<div class="charts">{figures}</div>'
    )


def _consistency(rowing: RowingResult, curves: Curves | None) -> str:
    rows = []
    for key, name in (("stroke_length_cv", "Stroke length CV"), ("drive_s_cv", "Drive time CV")):
        cells = "".join(
            _cell(role, key, getattr(getattr(rowing, role).consistency, key), 4) for role in ROLES
        )
        rows.append(f'<tr data-quantity="{esc(key)}"><th scope="row">{esc(name)}</th>{cells}</tr>')
    table = (
        '<table class="indicators" data-chart="rowing-consistency"><thead><tr><th>stroke to '
        "stroke (SD / mean)</th><th>reference</th><th>candidate</th></tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table>"
    )
    return "<h3>Stroke-to-stroke consistency</h3>" + table + _per_stroke(curves)


def _per_stroke(curves: Curves | None) -> str:
    tables = {role: None if curves is None else curves.strokes(role) for role in ROLES}
    if any(table is None for table in tables.values()):
        return '<p class="muted">The strokes one by one were not stored.</p>'
    panels = []
    for key, name, unit in (("length_mm", "stroke length", "mm"), ("drive_s", "drive time", "s")):
        series = []
        for role in ROLES:
            values = tables[role]
            assert values is not None
            y = np.array([np.nan if v is None else v for v in values[key]], dtype=np.float64)
            data = {"data-chart": "rowing-strokes", "data-quantity": key, "data-role": role}
            series.append(Series(np.arange(1, len(y) + 1, dtype=np.float64), y, role, data))
        title = f"{name}, stroke by stroke"
        panels.append(line_panel(series, title=title, x_label="stroke", y_label=unit))
    return (
        f'<figure data-chart="rowing-strokes"><div class="multiples">{"".join(panels)}</div>'
        "<figcaption>Each stroke's length and drive time, in order (reference solid, "
        "candidate dashed)</figcaption></figure>"
    )
