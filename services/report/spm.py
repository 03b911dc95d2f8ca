"""The report's SPM section: where in the cycle the two recordings differ, marker by marker.

For each chosen marker, one chart of the SPM statistic over 0-100 % of the
cycle (Hotelling's T², or t per axis with ``ttest2``), its critical threshold
at alpha (with t, at plus and minus it), and each significant cluster shaded
across the plot's height. Everything drawn carries its numbers:
``rect.cluster`` has ``data-start-pct``, ``data-end-pct``, ``data-p`` (and
``data-axis``, ``data-sign`` with t), and its x and width are those
percentages through the chart's x scale; ``line.threshold`` has
``data-threshold``; ``polyline.statistic`` has ``data-marker`` (and
``data-axis``). A T² that peaks more than ``ROOT_SCALE_RATIO`` times its
threshold is drawn on a square-root scale (T, ticks labelled in T²), which
keeps the threshold off the zero line; the legend says so. A marker the test
could not be run on says why, in words.
Then a table of every marker's test.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from services.report.svg import (
    Frame,
    Scale,
    Series,
    attrs,
    axes,
    box_of,
    data_number,
    esc,
    fitted,
    fmt,
    number,
    panel_head,
    polylines,
    text,
    tick_label,
    ticks,
)
from services.results.curves import Curves
from services.results.model import (
    MarkerHotelling,
    MarkerNotTested,
    MarkerTtest,
    SignedSpmCluster,
    SpmAxis,
    SpmCluster,
    SpmNotTested,
    SpmResult,
)

AXES: Final = ("x", "y", "z")
REASONS: Final = {
    "too_few_cycles": "too few cycles for the test",
    "too_few_axes": "it moves along fewer than 2 axes (Hotelling's T² needs 2)",
    "no_variation": "it does not move",
    "degenerate": "the test is degenerate on these cycles",
}
_TESTS: Final = {"hotellings2": "Hotelling's T²", "ttest2": "t per axis"}
# The plot is as wide as a page's column of two charts; the legend sits under it.
CHART_FRAME: Final = Frame(width=560.0, height=222.0, left=52.0, right=16.0, top=38.0, bottom=34.0)
_LEGEND_ROW: Final = 16.0
_SWATCH: Final = 18.0
_HEADROOM: Final = 1.08  # the y range goes a little past the larger of threshold and maximum
# T² is drawn on a square-root scale when it peaks more than this many times its threshold.
ROOT_SCALE_RATIO: Final = 10.0

MarkerSpmEntry = MarkerHotelling | MarkerTtest | MarkerNotTested


@dataclass(frozen=True, slots=True)
class _LegendItem:
    css_class: str
    kind: str  # "line" or "rect"
    label: str


def _legend_layout(
    items: Sequence[_LegendItem], frame: Frame
) -> list[tuple[_LegendItem, float, int]]:
    """Each item's x and row: left to right from the plot's left edge, wrapping."""
    placed = []
    x, row = frame.x0, 0
    for item in items:
        width = _SWATCH + 4.0 + box_of(0.0, 0.0, item.label, "legend").x1
        if x > frame.x0 and x + width > frame.width - 2.0:
            x, row = frame.x0, row + 1
        placed.append((item, x, row))
        x += width + 14.0
    return placed


def _legend(placed: list[tuple[_LegendItem, float, int]], top: float) -> str:
    parts = []
    for item, x, row in placed:
        middle = top + row * _LEGEND_ROW + _LEGEND_ROW / 2
        if item.kind == "rect":
            parts.append(
                f'<rect class="{esc(item.css_class)}" x="{fmt(x)}" y="{fmt(middle - 5)}"'
                f' width="{fmt(_SWATCH)}" height="10"/>'
            )
        else:
            parts.append(
                f'<line class="{esc(item.css_class)}" x1="{fmt(x)}" x2="{fmt(x + _SWATCH)}"'
                f' y1="{fmt(middle)}" y2="{fmt(middle)}"/>'
            )
        parts.append(text(x + _SWATCH + 4.0, middle + 4.0, item.label, "legend"))
    return "".join(parts)


def _tested_axes(entry: MarkerTtest) -> dict[str, SpmAxis]:
    return {axis: found for axis, found in entry.per_axis.items() if isinstance(found, SpmAxis)}


def spm_chart(
    entry: MarkerHotelling | MarkerTtest,
    statistic: np.ndarray | None,
    *,
    alpha: float,
    frame: Frame = CHART_FRAME,
) -> str:
    """One marker's SPM chart; ``statistic`` ``(points,)`` T² or ``(points, 3)`` t, or None
    when the curve was not stored (threshold and clusters are drawn all the same).

    ``frame.height`` is that of the plot with its axes; the legend under them
    adds to it."""
    tested: dict[str, SpmAxis] = {}
    legend: list[_LegendItem] = [_LegendItem("cluster", "rect", "significant cluster")]
    y_format: Callable[[float], str] = tick_label
    rooted = False
    if isinstance(entry, MarkerHotelling):
        peak = max(entry.threshold, entry.max_statistic)
        # A T² peaking far above its threshold would flatten the threshold onto 0: its
        # square root, the T the test's distance is, keeps both in view.
        rooted = peak > ROOT_SCALE_RATIO * entry.threshold
        if rooted:
            y_domain = (0.0, math.sqrt(peak) * _HEADROOM)
            y_format = _squared
        else:
            y_domain = (0.0, peak * _HEADROOM)
        y_label, title = "T²", f"{entry.label} · {_TESTS['hotellings2']}"
        threshold = f"threshold {number(entry.threshold, 2)} (α {alpha:g})"
        legend[:0] = [
            _LegendItem("statistic", "line", "T², square-root scale" if rooted else "T²"),
            _LegendItem("threshold", "line", threshold),
        ]
    else:
        tested = _tested_axes(entry)
        peak = max([max(a.threshold, a.max_statistic) for a in tested.values()] + [1.0])
        y_domain = (-peak * _HEADROOM, peak * _HEADROOM)
        y_label, title = "t", f"{entry.label} · {_TESTS['ttest2']}"
        legend[:0] = [
            _LegendItem(f"statistic axis-{axis}", "line", f"t {axis}, ±{number(a.threshold, 2)}")
            for axis, a in tested.items()
        ] + [_LegendItem("threshold neutral", "line", f"± threshold (α {alpha:g})")]
        legend[-1] = _LegendItem("cluster neutral", "rect", "cluster (in its axis' colour)")
    frame = fitted(frame, ticks(0.0, 100.0), ticks(*y_domain), y_label, y_format)
    placed = _legend_layout(legend, frame)
    rows = 1 + max(row for _, _, row in placed)
    legend_top = frame.y0 + frame.bottom
    frame = dataclasses.replace(
        frame,
        height=frame.height + rows * _LEGEND_ROW + 4.0,
        bottom=frame.bottom + rows * _LEGEND_ROW + 4.0,
    )
    x_scale = Scale(0.0, 100.0, frame.x0, frame.x1)
    y_scale = Scale(y_domain[0], y_domain[1], frame.y0, frame.y1)
    parts = [
        panel_head(frame, title, "panel spm"),
        _clusters(entry, tested, x_scale, frame),
        axes(x_scale, y_scale, frame, "% of the cycle", y_label, y_format),
    ]
    if isinstance(entry, MarkerHotelling):
        at = math.sqrt(entry.threshold) if rooted else entry.threshold
        parts.append(_threshold(entry.threshold, at, y_scale, frame, None))
        if statistic is not None and np.ndim(statistic) == 1:
            drawn = np.sqrt(np.maximum(statistic, 0.0)) if rooted else statistic
            parts.append(_curve(entry.label, drawn, None, x_scale, y_scale))
    else:
        for axis, found in tested.items():
            parts.append(_threshold(found.threshold, found.threshold, y_scale, frame, axis))
            parts.append(_threshold(-found.threshold, -found.threshold, y_scale, frame, axis))
            if statistic is not None and np.ndim(statistic) == 2:
                column = statistic[:, AXES.index(axis)]
                parts.append(_curve(entry.label, column, axis, x_scale, y_scale))
    parts.append(_legend(placed, legend_top))
    parts.append("</svg>")
    return "".join(parts)


def _clusters(
    entry: MarkerHotelling | MarkerTtest, tested: dict[str, SpmAxis], x_scale: Scale, frame: Frame
) -> str:
    found: list[tuple[SpmCluster, str | None]] = []
    if isinstance(entry, MarkerHotelling):
        found = [(c, None) for c in entry.clusters]
    else:
        found = [(c, axis) for axis, a in tested.items() for c in a.clusters]
    parts = []
    for cluster, axis in found:
        start = min(max(cluster.start_pct, 0.0), 100.0)
        end = min(max(cluster.end_pct, 0.0), 100.0)
        data = {
            "data-start-pct": data_number(cluster.start_pct),
            "data-end-pct": data_number(cluster.end_pct),
            "data-p": data_number(cluster.p),
        }
        if axis is not None:
            data["data-axis"] = axis
        if isinstance(cluster, SignedSpmCluster):
            data["data-sign"] = str(cluster.sign)
        tip = f"{_cluster_text(cluster)}, of the cycle" + (f" along {axis}" if axis else "")
        parts.append(
            f'<rect class="cluster{f" axis-{axis}" if axis else ""}"{attrs(data)}'
            f' x="{fmt(x_scale(start))}" y="{fmt(frame.y1)}"'
            f' width="{fmt(x_scale(end) - x_scale(start))}" height="{fmt(frame.y0 - frame.y1)}">'
            f"<title>{esc(tip)}</title></rect>"
        )
    return "".join(parts)


def _threshold(value: float, at: float, y_scale: Scale, frame: Frame, axis: str | None) -> str:
    """The threshold ``value``'s line, drawn at ``at`` on ``y_scale``."""
    data = {"data-threshold": data_number(value)}
    if axis is not None:
        data["data-axis"] = axis
    css = "threshold" + (f" axis-{axis}" if axis else "")
    py = fmt(y_scale(at))
    return (
        f'<line class="{css}"{attrs(data)} x1="{fmt(frame.x0)}" x2="{fmt(frame.x1)}"'
        f' y1="{py}" y2="{py}"/>'
    )


def _curve(label: str, values: np.ndarray, axis: str | None, x_scale: Scale, y_scale: Scale) -> str:
    y = np.asarray(values, dtype=np.float64)
    x = np.linspace(0.0, 100.0, len(y))
    data = {"data-marker": label, "data-chart": "spm-statistic"}
    if axis is not None:
        data["data-axis"] = axis
    css = "statistic" + (f" axis-{axis}" if axis else "")
    return polylines(Series(x, y, css, data), x, y, x_scale, y_scale)


def _squared(root: float) -> str:
    """A square-root axis' tick (round in T) labelled with the T² it stands for."""
    return tick_label(round(root * root, 9))


def _p(value: float) -> str:
    return "< 0.001" if value < 0.001 else f"{value:.3f}"


def _cluster_text(cluster: SpmCluster) -> str:
    """``12.0–31.5 % (p 0.004)``, and with t which way the candidate lies."""
    how = f"p {_p(cluster.p)}"
    if isinstance(cluster, SignedSpmCluster):
        how += ", the candidate " + ("above" if cluster.sign > 0 else "below")
    return f"{number(cluster.start_pct, 1)}–{number(cluster.end_pct, 1)} % ({how})"


def _clusters_text(clusters: Sequence[SpmCluster]) -> str:
    return "; ".join(_cluster_text(c) for c in clusters) if clusters else "none"


def _why(entry: MarkerNotTested | SpmNotTested) -> str:
    words = REASONS.get(entry.reason, entry.reason)
    return words + (f": {entry.detail}" if entry.detail else "")


def _statistic(curves: Curves | None, label: str) -> np.ndarray | None:
    if curves is None or curves.spm_statistic is None or label not in curves.labels:
        return None
    return np.asarray(curves.spm_statistic[curves.labels.index(label)], dtype=np.float64)


def _has_cluster(entry: MarkerSpmEntry) -> bool:
    if isinstance(entry, MarkerHotelling):
        return bool(entry.clusters)
    if isinstance(entry, MarkerTtest):
        return any(a.clusters for a in _tested_axes(entry).values())
    return False


def spm_section(spm: SpmResult, labels: Sequence[str], curves: Curves | None) -> str:
    """The whole section: a chart (or the reason) per marker of ``labels``, then every
    marker's test in a table."""
    by_label = {entry.label: entry for entry in spm.markers}
    tested = [e for e in spm.markers if not isinstance(e, MarkerNotTested)]
    with_cluster = [e for e in spm.markers if _has_cluster(e)]
    unit = "marker" if spm.test == "hotellings2" else "marker (each axis on its own)"
    intro = (
        f"<p>Statistical Parametric Mapping (spm1d, {esc(_TESTS[spm.test])}), each {unit} "
        f"tested on its own at α = {esc(f'{spm.alpha:g}')}: the reference's cycles against "
        f"the candidate's, each time-normalised to {esc(spm.points)} points (0 to 100 % of the "
        "cycle). Where the statistic crosses the threshold (random field theory) the "
        "recordings differ there beyond their cycle-to-cycle variation: the shaded "
        f"clusters. {len(with_cluster)} of {len(tested)} markers tested have a cluster. "
        "No correction across markers or axes: with many markers, about α of them show a "
        "cluster by chance alone.</p>"
    )
    figures = []
    for label in labels:
        entry = by_label.get(label)
        if entry is None:
            continue
        if isinstance(entry, MarkerNotTested):
            data = {"data-marker": label, "data-reason": entry.reason}
            figures.append(
                f'<p class="spm-reason"{attrs(data)}><strong>{esc(label)}</strong>: '
                f"not tested, {esc(_why(entry))}.</p>"
            )
            continue
        chart = spm_chart(entry, _statistic(curves, label), alpha=spm.alpha)
        figures.append(
            f'<figure class="spm" data-chart="spm" data-marker="{esc(label)}">{chart}'
            f"<figcaption>{esc(label)}: {esc(_caption(entry))}</figcaption></figure>"
        )
    return (
        '<section data-section="spm"><h2>Where in the cycle they differ</h2>'
        + intro
        + f'<div class="charts">{"".join(figures)}</div>'
        + _table(spm)
        + "</section>"
    )


def _caption(entry: MarkerHotelling | MarkerTtest) -> str:
    counts = entry.cycles
    used = f"{counts.reference} reference and {counts.candidate} candidate cycles"
    left = counts.reference_left_out + counts.candidate_left_out
    if left:
        used += f" ({left} left out for a missing sample)"
    if isinstance(entry, MarkerHotelling):
        return f"{used}; clusters: {_clusters_text(entry.clusters)}."
    parts = []
    for axis, found in entry.per_axis.items():
        if isinstance(found, SpmAxis):
            parts.append(f"{axis}: {_clusters_text(found.clusters)}")
        else:
            parts.append(f"{axis}: not tested, {_why(found)}")
    return f"{used}; clusters {'; '.join(parts)}."


def _table(spm: SpmResult) -> str:
    rows = []
    for entry in spm.markers:
        cycles = f"{entry.cycles.reference} / {entry.cycles.candidate}" + (
            f" ({entry.cycles.reference_left_out} / {entry.cycles.candidate_left_out} left out)"
            if entry.cycles.reference_left_out or entry.cycles.candidate_left_out
            else ""
        )
        head = f'<tr data-marker="{esc(entry.label)}"><th scope="row">{esc(entry.label)}</th>'
        head += f'<td class="num">{esc(cycles)}</td>'
        if isinstance(entry, MarkerNotTested):
            rows.append(f'{head}<td colspan="4">not tested: {esc(_why(entry))}</td></tr>')
        elif isinstance(entry, MarkerHotelling):
            rows.append(
                f'{head}<td>all</td><td class="num">{number(entry.threshold, 2)}</td>'
                f'<td class="num">{number(entry.max_statistic, 2)}</td>'
                f"<td>{esc(_clusters_text(entry.clusters))}</td></tr>"
            )
        else:
            for k, (axis, found) in enumerate(entry.per_axis.items()):
                start = head if k == 0 else "<tr><td></td><td></td>"
                if isinstance(found, SpmAxis):
                    rows.append(
                        f'{start}<td>{esc(axis)}</td><td class="num">{number(found.threshold, 2)}'
                        f'</td><td class="num">{number(found.max_statistic, 2)}</td>'
                        f"<td>{esc(_clusters_text(found.clusters))}</td></tr>"
                    )
                else:
                    rows.append(
                        f'{start}<td>{esc(axis)}</td><td colspan="3">not tested: '
                        f"{esc(_why(found))}</td></tr>"
                    )
    statistic = "T²" if spm.test == "hotellings2" else "|t|"
    return (
        f"<details><summary>Every marker's test ({len(spm.markers)})</summary>"
        '<table class="indicators" data-table="spm"><thead><tr><th>marker</th>'
        "<th>cycles (reference / candidate)</th><th>axes</th>"
        f"<th>threshold</th><th>largest {statistic}</th><th>clusters (% of the cycle, p)</th>"
        "</tr></thead><tbody>" + "".join(rows) + "</tbody></table></details>"
    )
