"""The report's decomposition table: what kind of difference each marker shows.

One row per marker (the pooled row first, then the markers drawn; every
marker in a collapsed table below): the offset per axis in mm, the gain per
axis, the timing (in % of the cycle with cycles, in seconds without) and the
shape RMSE in mm, each column explained in one line. Every figure's cell
carries ``data-marker`` (``pooled`` for the pooled row), ``data-quantity``
(``offset_mm.x``, ``gain.y``, ``timing``, ``shape_rmse_mm``) and
``data-value`` (the result's number, ``null`` when undefined).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from services.report.svg import attrs, data_number, esc, number
from services.results.model import (
    DifferenceFigures,
    DifferenceResult,
    MarkerDifferenceFigures,
    MarkerDifferenceMissing,
)

AXES: Final = ("x", "y", "z")
POOLED: Final = "pooled"
_TIMING: Final = {
    "pct_cycle": ("% of the cycle", 2),
    "s": ("s", 3),
}


def _columns(timing_unit: str) -> list[tuple[str, str]]:
    """(column, its one-line explanation), in the table's order."""
    unit, _ = _TIMING[timing_unit]
    shift = (
        "the shift in % of the cycle that best lines up the two mean cycles"
        if timing_unit == "pct_cycle"
        else "the lag in seconds of the best correlation of the two recordings"
    )
    return [
        ("offset x, y, z (mm)", "the candidate's mean position minus the reference's, per axis"),
        ("gain x, y, z", "the candidate's standard deviation over the reference's, per axis: "
         "1 the same range of movement, 1.2 a fifth larger"),
        (f"timing ({unit})", f"{shift}; positive: the candidate is later"),
        ("shape RMSE (mm)", "what is left after removing the timing, the offset and the gain "
         "(in that order): a difference in the shape of the movement itself"),
    ]  # fmt: skip


def _cell(marker: str, quantity: str, value: float | None, digits: int) -> str:
    data = {"data-marker": marker, "data-quantity": quantity, "data-value": data_number(value)}
    return f'<td class="num"{attrs(data)}>{number(value, digits)}</td>'


def _row(marker: str, name: str, figures: DifferenceFigures, timing_digits: int) -> str:
    offset = figures.offset_mm or [None, None, None]
    gain = figures.gain or [None, None, None]
    cells = [_cell(marker, f"offset_mm.{a}", offset[k], 2) for k, a in enumerate(AXES)]
    cells += [_cell(marker, f"gain.{a}", gain[k], 3) for k, a in enumerate(AXES)]
    cells.append(_cell(marker, "timing", figures.timing, timing_digits))
    cells.append(_cell(marker, "shape_rmse_mm", figures.shape_rmse_mm, 2))
    why = figures.reason if isinstance(figures, MarkerDifferenceMissing) else ""
    css = ' class="pooled"' if marker == POOLED else ""
    return (
        f'<tr{css} data-marker="{esc(marker)}"><th scope="row">{esc(name)}</th>'
        + "".join(cells)
        + f'<td class="muted">{esc(why)}</td></tr>'
    )


def _table(
    difference: DifferenceResult,
    entries: Sequence[MarkerDifferenceFigures],
    with_pooled: bool,
    table: str,
) -> str:
    _, digits = _TIMING[difference.timing_unit]
    unit, _ = _TIMING[difference.timing_unit]
    rows = []
    if with_pooled:
        rows.append(_row(POOLED, "all markers (pooled)", difference.pooled, digits))
    rows += [_row(e.label, e.label, e, digits) for e in entries]
    head = (
        '<tr><th rowspan="2">marker</th><th colspan="3">offset (mm)</th>'
        '<th colspan="3">gain</th>'
        f'<th rowspan="2">timing ({esc(unit)})</th><th rowspan="2">shape RMSE (mm)</th>'
        '<th rowspan="2"></th></tr><tr>' + "".join(f"<th>{a}</th>" for a in AXES) * 2 + "</tr>"
    )
    return (
        f'<table class="indicators difference" data-table="{esc(table)}"><thead>{head}</thead>'
        f"<tbody>{''.join(rows)}</tbody></table>"
    )


def difference_section(difference: DifferenceResult, labels: Sequence[str]) -> str:
    """The section: the pooled row and the markers ``labels``, the columns explained,
    and every marker in a collapsed table."""
    by_label = {e.label: e for e in difference.per_marker}
    chosen = [by_label[label] for label in labels if label in by_label]
    explained = "".join(
        f"<li><strong>{esc(name)}</strong>: {esc(meaning)}.</li>"
        for name, meaning in _columns(difference.timing_unit)
    )
    return (
        '<section data-section="difference"><h2>What kind of difference</h2>'
        "<p>Each marker's difference split in four (the README gives the formulas). The "
        "pooled row is the mean over the markers of their signed offsets and timings, their "
        "mean gain, and the root mean square of their shape RMSEs.</p>"
        + _table(difference, chosen, True, "difference")
        + f'<ul class="columns">{explained}</ul>'
        + f"<details><summary>Every marker ({len(difference.per_marker)})</summary>"
        + _table(difference, difference.per_marker, False, "difference-all")
        + "</details></section>"
    )
