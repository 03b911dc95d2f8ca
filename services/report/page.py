"""The report page: one self-contained HTML document from a result and its trajectories.

Self-contained: inline CSS and inline SVG, no script, no font, no image and
no request to anything; a Content-Security-Policy in the page itself
(``default-src 'none'``) holds a saved copy to that too. Every string from the
data (labels come from the files, names from the uploader) is escaped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Final, cast

import numpy as np

from services.errors import InvalidOptions
from services.options import ComparisonOptionsV2, parse_options
from services.report.bars import Bar, DissimilarityScale, bar_chart
from services.report.data import RecordingInfo, ReportInput
from services.report.difference import difference_section
from services.report.markers import DEFAULT_COUNT, MarkerChoice
from services.report.rowing import rowing_section
from services.report.spm import spm_section
from services.report.style import CSS
from services.report.svg import Series, esc, line_panel, number
from services.report.trajectories import Traces
from services.results.curves import Curves
from services.results.model import (
    ComparisonResult,
    CyclesResult,
    Indicators,
    MarkerResult,
    RecordingFacts,
    Spread,
)

CSP: Final = "default-src 'none'; style-src 'unsafe-inline'; img-src data:; base-uri 'none'"
AXES: Final = ("x", "y", "z")


@dataclass(frozen=True, slots=True)
class Links:
    """Where the page points (paths, or absolute URLs when the public address is known)."""

    result: str  # GET /v1/comparisons/{id}
    csv: str  # GET /v1/comparisons/{id}/markers.csv
    report: str  # this page, without a query


@dataclass(frozen=True, slots=True)
class _Indicator:
    key: str
    name: str
    unit: str
    meaning: str
    digits: int
    pooled: str  # how the pooled (and per-axis) value is made from the channels


# The two ways a pooled value is made (services/analysis/measures.py): from the sums
# over every sample at once, or as the mean of each channel's own value.
_SUMS: Final = "from every sample at once"
_MEAN: Final = "mean over channels"

_INDICATORS: Final = (
    _Indicator("pearson", "Pearson r", "", "pooled correlation of every marker, axis and "
               "frame: 1 is the same shape, 0 none, below 0 opposite", 4, _SUMS),
    _Indicator("mse", "MSE", "mm²", "mean squared difference per coordinate", 2, _SUMS),
    _Indicator("rmse", "RMSE", "mm", "root of the MSE: a typical distance per coordinate", 2,
               _SUMS),
    _Indicator("mae", "MAE", "mm", "mean absolute difference per coordinate; a few large "
               "errors weigh less than in the RMSE", 2, _SUMS),
    _Indicator("rmse_pct_rom", "RMSE / ROM", "%", "the RMSE as a share of the reference's "
               "mean range of motion", 2, "pooled RMSE over the mean of the channels' ROM"),
    _Indicator("cmc", "CMC", "", "coefficient of multiple correlation (Ferrari et al. 2010): "
               "1 for identical curves; offset, gain and shape all lower it", 4, _MEAN),
    _Indicator("linear_fit.a1", "fit slope a1", "", "candidate against reference, "
               "least squares: the amplitude ratio (1: the same amplitude)", 4, _MEAN),
    _Indicator("linear_fit.a0", "fit offset a0", "mm", "the intercept of that line: the "
               "offset between the two", 2, _MEAN),
    _Indicator("linear_fit.r2", "fit R²", "", "the R² of that line: the similarity of shape, "
               "blind to offset and scale", 4, _MEAN),
)  # fmt: skip

_POOLED_NOTE: Final = (
    '<p class="muted" data-note="pooled">A <em>channel</em> is one marker along one axis. '
    "The pooled and per-axis r, MSE, RMSE and MAE are computed from every sample of their "
    "channels at once. CMC and the fit's a1, a0 and R² are fitted channel by channel and the "
    "pooled (or per-axis) value is the mean of the channels' values (weighted when markers "
    "are), so the pooled fit R² is not the square of the pooled r. RMSE / ROM divides the "
    "pooled RMSE by the mean of the channels' ranges of motion.</p>"
)


def render_report(
    source: ReportInput,
    choice: MarkerChoice,
    traces: Traces | None,
    traces_missing: str | None,
    links: Links,
    curves: Curves | None = None,
) -> str:
    """The whole page. ``traces`` None: ``traces_missing`` says why there are no trajectories;
    ``curves``: the comparison's stored curves (mean cycles, rowing strokes), if any."""
    result = source.result
    title = f"Comparison {source.comparison_id}"
    body = [
        _header(source, links),
        _indicators(result),
        _warnings(result),
        _marker_bars(result, choice),
        _trajectories(choice, traces, traces_missing, links),
    ]
    if result.rowing is not None:
        body.append(rowing_section(result.rowing, curves))
    if result.cycles is not None:
        body.append(_cycles(result.cycles, choice, curves))
    if result.spm is not None:
        body.append(spm_section(result.spm, choice.labels, curves))
    if result.difference is not None:
        body.append(difference_section(result.difference, choice.labels))
    body.append(
        f'<footer><p>Per-marker results as CSV: <a href="{esc(links.csv)}" download>'
        f'{esc(links.csv)}</a>; the full result as JSON: <a href="{esc(links.result)}">'
        f"{esc(links.result)}</a> (both need the same API key as this page).</p></footer>"
    )
    return (
        "<!DOCTYPE html>\n"
        '<html lang="en"><head><meta charset="utf-8">'
        f'<meta http-equiv="Content-Security-Policy" content="{esc(CSP)}">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{esc(title)} · c3dsim</title><style>{CSS}</style></head>"
        f'<body><main data-comparison="{esc(source.comparison_id)}">'
        + "".join(body)
        + "</main></body></html>\n"
    )


# --------------------------------------------------------------------------- header


def _header(source: ReportInput, links: Links) -> str:
    result = source.result
    rows = [
        ("Reference", _recording(source.reference, result.reference)),
        ("Candidate", _recording(source.candidate, result.candidate)),
        ("Compared", _compared(result)),
        ("Options", esc(options_in_short(_options(source)))),
        ("Algorithm", esc(source.algorithm_version)),
        ("Computed", esc(_when(source.computed_at))
         + f' <span class="muted">(requested {esc(_when(source.created_at))})</span>'),
    ]  # fmt: skip
    items = "".join(f"<dt>{name}</dt><dd>{value}</dd>" for name, value in rows)
    return (
        f"<header><h1>Comparison report</h1>"
        f'<p class="muted">comparison <code>{esc(source.comparison_id)}</code> · '
        f'<a href="{esc(links.csv)}">per-marker CSV</a></p><dl class="meta">{items}</dl></header>'
    )


def _options(source: ReportInput) -> dict[str, Any]:
    # Stored options may be of an older schema: read as the comparison read them.
    try:
        return parse_options(source.options).model_dump()
    except InvalidOptions:
        return source.result.options.model_dump()


def _recording(info: RecordingInfo, summary: RecordingFacts) -> str:
    if info.id is None:
        return '<span class="muted">deleted (the numbers below were kept)</span>'
    parts = [f"<strong>{esc(info.filename or 'unnamed upload')}</strong>"]
    parts.append(f"<code>{esc(info.id)}</code>")
    for name, value in (("subject", info.subject), ("session", info.session),
                        ("trial", info.trial)):  # fmt: skip
        if value:
            parts.append(f"{name} <strong>{esc(value)}</strong>")
    if summary.frames is not None:
        rate = summary.rate_hz
        at = f" at {esc(f'{rate:g}')} Hz" if rate is not None else ""
        parts.append(f"{esc(summary.frames)} frames{at}, {esc(summary.markers)} markers")
    return " · ".join(parts)


def _compared(result: ComparisonResult) -> str:
    shown = f"{result.coverage * 100:.1f} %"
    return esc(
        f"{result.markers_compared} markers over {result.frames_compared} frames; "
        f"coverage {shown} of the (frame, marker) samples"
    )


def _when(moment: datetime) -> str:
    return moment.astimezone(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def options_in_short(options: dict[str, Any]) -> str:
    """The options that differ from the defaults, as ``path=value``; the defaults say so."""
    defaults = ComparisonOptionsV2().model_dump()
    changed: list[str] = []

    def walk(prefix: str, value: Any, default: Any) -> None:
        if isinstance(value, dict) and isinstance(default, dict) and default:
            for key in sorted(set(value) | set(default)):
                if key != "schema_version":
                    walk(f"{prefix}{key}.", value.get(key), default.get(key))
        elif value != default:
            changed.append(f"{prefix.rstrip('.')}={json.dumps(value, ensure_ascii=False)}")

    walk("", options, defaults)
    if not changed:
        return "the defaults: the paper's frame-by-frame comparison"
    return ", ".join(changed)


# ----------------------------------------------------------------------- indicators


def _lookup(entry: Indicators, key: str) -> float | None:
    value: Any = entry
    for part in key.split("."):
        value = getattr(value, part)
    return cast(float | None, value)


def _indicators(result: ComparisonResult) -> str:
    pooled, undefined = result.indicators, result.undefined
    rows = []
    for ind in _INDICATORS:
        cells = [number(_lookup(pooled, ind.key), ind.digits)]
        cells += [number(_lookup(result.per_axis.axis(axis), ind.key), ind.digits) for axis in AXES]
        why = undefined.get(ind.key)
        pooled_cell = (
            f'<td class="num" title="{esc(why.value + ": " + why.text)}">{cells[0]}</td>'
            if why
            else f'<td class="num">{cells[0]}</td>'
        )
        rows.append(
            f'<tr data-indicator="{esc(ind.key)}"><th scope="row">{esc(ind.name)}</th>'
            + pooled_cell
            + "".join(f'<td class="num">{c}</td>' for c in cells[1:])
            + f"<td>{esc(ind.unit or '—')}</td><td>{esc(ind.meaning)}</td>"
            f'<td class="muted">{esc(ind.pooled)}</td></tr>'
        )
    return (
        "<section><h2>Indicators</h2>"
        '<table class="indicators"><thead><tr><th>indicator</th><th>pooled</th><th>x</th>'
        "<th>y</th><th>z</th><th>unit</th><th>meaning</th><th>pooled as</th></tr></thead><tbody>"
        + "".join(rows)
        + "</tbody></table>"
        + _POOLED_NOTE
        + "</section>"
    )


def _warnings(result: ComparisonResult) -> str:
    items = [esc(w) for w in result.warnings]
    mirror = result.mirror
    if mirror.suspected and mirror.best_axis is not None:
        items.append(
            esc(
                f"A mirror image is suspected: with the candidate's {mirror.best_axis} "
                "axis negated the pooled r would be "
                f"{number(mirror.reflected.get(mirror.best_axis), 4)}."
            )
        )
    if result.anticorrelated:
        items.append("The pooled r is negative: the movements run opposite ways.")
    for role in ("reference", "candidate"):
        labels: list[str] = getattr(result.unmatched, role)
        if labels:
            items.append(
                f"Only in the {role}, not compared: " + esc(", ".join(str(x) for x in labels))
            )
    if not items:
        return '<section><h2>Warnings</h2><p class="muted">None.</p></section>'
    return (
        '<section><h2>Warnings</h2><ul class="warnings">'
        + "".join(f"<li>{item}</li>" for item in items)
        + "</ul></section>"
    )


# ------------------------------------------------------------------ per-marker bars

# Said wherever r is drawn as bars: the scale is not the 0-1 one a reader assumes.
_R_SCALE_NOTE: Final = (
    '<p class="muted" data-note="r-scale">The r bars show 1 − r on a log scale, so that '
    "values all close to 1 stand apart: each tick is a tenfold step (0.9, 0.99, 0.999 ...), "
    "and the longer the bar the less similar. An r above 0.999999 draws no bar.</p>"
)


def _marker_bars(result: ComparisonResult, choice: MarkerChoice) -> str:
    per_marker = result.per_marker
    chosen = set(choice.labels)

    def bar(entry: MarkerResult, measure: str) -> Bar:
        label = entry.label
        value: float | None = getattr(entry, measure)
        text = number(value, 4) if measure == "pearson" else number(value, 2) + " mm"
        tooltip = (
            f"{label}: r {number(entry.pearson, 4)}, RMSE "
            f"{number(entry.rmse, 2)} mm, {entry.frames} frames compared"
        )
        return Bar(
            label=label,
            value=value,
            text=text,
            tooltip=tooltip,
            css_class="bar chosen" if label in chosen else "bar",
        )

    def rank(measure: str, descending: bool) -> list[MarkerResult]:
        defined = [e for e in per_marker if getattr(e, measure) is not None]
        rest = [e for e in per_marker if getattr(e, measure) is None]
        return sorted(defined, key=lambda e: float(getattr(e, measure)), reverse=descending) + rest

    by_r = bar_chart(
        [bar(e, "pearson") for e in rank("pearson", descending=False)],
        title="Pearson r per marker (least similar first)",
        scale=DissimilarityScale.over([e.pearson for e in per_marker if e.pearson is not None]),
    )
    by_rmse = bar_chart(
        [bar(e, "rmse") for e in rank("rmse", descending=True)],
        title="RMSE per marker, mm (largest first)",
    )
    return (
        "<section><h2>Per marker</h2>"
        '<p class="muted">Every compared marker; the markers drawn below are highlighted. '
        "Hover a bar for its numbers; the CSV export has every indicator per marker and axis.</p>"
        + _R_SCALE_NOTE
        + f'<div class="charts"><figure data-chart="pearson">{by_r}</figure>'
        f'<figure data-chart="rmse">{by_rmse}</figure></div></section>'
    )


# -------------------------------------------------------------------- trajectories


def _legend() -> str:
    return (
        '<svg xmlns="http://www.w3.org/2000/svg" class="legend" width="300" height="18"'
        ' viewBox="0 0 300 18" role="img" aria-label="legend">'
        '<line class="reference" x1="0" x2="28" y1="9" y2="9"/>'
        '<text x="34" y="13">reference</text>'
        '<line class="candidate" x1="120" x2="148" y1="9" y2="9"/>'
        '<text x="154" y="13">candidate</text></svg>'
    )


def _choice_note(choice: MarkerChoice, links: Links) -> str:
    names = esc(", ".join(choice.labels))
    if choice.by_default:
        return (
            f'<p class="choice">Drawn: the {DEFAULT_COUNT} least similar markers by r (ties '
            f"broken by the larger RMSE): <strong>{names}</strong>. Others: "
            f"<code>{esc(links.report)}?markers=LASI,RASI</code> (labels as in the charts).</p>"
        )
    return f'<p class="choice">Drawn: the markers asked for: <strong>{names}</strong>.</p>'


def _trajectories(
    choice: MarkerChoice, traces: Traces | None, missing: str | None, links: Links
) -> str:
    head = f"<section><h2>Trajectories</h2>{_choice_note(choice, links)}"
    if traces is None:
        return f'{head}<p class="muted">No trajectories: {esc(missing or "")}</p></section>'
    figures = []
    for trace in traces.markers:
        panels = []
        for a, axis in enumerate(AXES):
            series = [
                Series(
                    trace.reference_t_s,
                    trace.reference_mm[:, a],
                    "reference",
                    {"data-marker": trace.label, "data-role": "reference", "data-axis": axis},
                ),
                Series(
                    trace.candidate_t_s,
                    trace.candidate_mm[:, a],
                    "candidate",
                    {"data-marker": trace.label, "data-role": "candidate", "data-axis": axis},
                ),
            ]
            panels.append(
                line_panel(
                    series,
                    title=f"{trace.label} · {axis}",
                    x_label="time, s",
                    y_label="mm",
                    x_domain=traces.span_s,
                )
            )
        figures.append(
            f'<figure class="marker" data-marker="{esc(trace.label)}">'
            f"<figcaption>{esc(trace.label)}</figcaption>"
            f'<div class="multiples">{"".join(panels)}</div></figure>'
        )
    return (
        f'{head}<p class="muted">{esc(traces.note)} Positions as recorded (before gap filling, '
        f"filtering or spatial alignment), in mm; gaps are left open.</p>{_legend()}"
        + "".join(figures)
        + "</section>"
    )


# -------------------------------------------------------------------------- cycles


def _cycles(cycles: CyclesResult, choice: MarkerChoice, curves: Curves | None) -> str:
    return (
        "<section><h2>Cycles</h2>"
        + _cycles_found(cycles)
        + _cycle_summary(cycles)
        + _cycle_bars(cycles)
        + _mean_cycles(cycles, choice, curves)
        + "</section>"
    )


def _cycles_found(cycles: CyclesResult) -> str:
    parts = []
    for found, role in ((cycles.reference, "reference"), (cycles.candidate, "candidate")):
        parts.append(f"the {role} {esc(found.count)} (from {esc(found.source)})")
    pairing = (
        "each candidate cycle against the reference's mean cycle"
        if cycles.pairing == "mean"
        else "cycles paired by their order"
    )
    return (
        f"<p>Cycles found: {'; '.join(parts)}. Compared {esc(pairing)}, each cycle "
        f"time-normalised to {esc(cycles.points)} points (0 to 100 %).</p>"
    )


def _cycle_summary(cycles: CyclesResult) -> str:
    rows = []
    for key, name, unit, digits in (
        ("pearson", "Pearson r", "", 4),
        ("mse", "MSE", "mm²", 2),
        ("rmse", "RMSE", "mm", 2),
        ("mae", "MAE", "mm", 2),
    ):
        entry: Spread = getattr(cycles.summary, key)
        rows.append(
            f'<tr data-indicator="{esc(key)}"><th scope="row">{esc(name)}</th>'
            f'<td class="num">{number(entry.mean, digits)}</td>'
            f'<td class="num">{number(entry.sd, digits)}</td>'
            f'<td class="num">{esc(entry.cycles)}</td><td>{esc(unit or "—")}</td></tr>'
        )
    return (
        '<table class="indicators"><thead><tr><th>per cycle</th><th>mean</th><th>SD</th>'
        "<th>cycles</th><th>unit</th></tr></thead><tbody>" + "".join(rows) + "</tbody></table>"
    )


def _cycle_bars(cycles: CyclesResult) -> str:
    most, least = cycles.most_similar, cycles.least_similar
    # Ranking needs two cycles to tell apart: with one, "most" and "least" name the same.
    ranked = most is not None and least is not None and most != least
    found = cycles.candidate.cycles
    bars = []
    for entry in cycles.per_cycle:
        index = entry.index
        rank = None
        if ranked:
            rank = "most" if index == most else "least" if index == least else None
        text = number(entry.pearson, 4)
        if rank is not None:
            text += f" ({rank} similar)"
        where = ""
        c = entry.candidate_cycle
        if 0 <= c < len(found):
            start, duration = found[c].start_s, found[c].duration_s
            where = f"; candidate cycle {c} from {number(start, 2)} s for {number(duration, 2)} s"
        bars.append(
            Bar(
                label=f"cycle {index}",
                value=entry.pearson,
                text=text,
                tooltip=f"cycle {index}: r {number(entry.pearson, 4)}, RMSE "
                f"{number(entry.rmse, 2)} mm{where}",
                data={"data-index": str(index), **({"data-rank": rank} if rank else {})},
                css_class=f"bar {rank}" if rank else "bar",
            )
        )
    chart = bar_chart(
        bars,
        title="Pearson r per cycle (in order)",
        scale=DissimilarityScale.over(
            [c.pearson for c in cycles.per_cycle if c.pearson is not None]
        ),
    )
    if ranked:
        caption = (
            f"Most similar: cycle {esc(most)}; least similar: cycle {esc(least)} (indices as in "
            "the JSON, from 0)."
        )
    elif len(cycles.per_cycle) == 1:
        caption = "One cycle compared: there is no other to rank it against."
    else:
        caption = "No two cycles to rank: r is undefined in all but one of them, or in all."
    return (
        f'<figure data-chart="cycle-pearson">{chart}<figcaption data-caption="cycle-rank">'
        f"{caption}</figcaption></figure>"
    )


def _mean_cycles(cycles: CyclesResult, choice: MarkerChoice, curves: Curves | None) -> str:
    figures = []
    for label in choice.labels:
        ref = None if curves is None else curves.mean_cycle("reference", label)
        cand = None if curves is None else curves.mean_cycle("candidate", label)
        if ref is None or cand is None:
            continue
        percent = np.linspace(0.0, 100.0, len(ref))
        panels = []
        for a, axis in enumerate(AXES):
            data = {"data-marker": label, "data-axis": axis, "data-chart": "mean-cycle"}
            series = [
                Series(percent, ref[:, a], "reference", {**data, "data-role": "reference"}),
                Series(
                    np.linspace(0.0, 100.0, len(cand)),
                    cand[:, a],
                    "candidate",
                    {**data, "data-role": "candidate"},
                ),
            ]
            panels.append(
                line_panel(series, title=f"{label} · {axis}, mean cycle", x_label="%", y_label="mm")
            )
        figures.append(
            f'<figure class="marker mean-cycle" data-marker="{esc(label)}">'
            f"<figcaption>{esc(label)}: mean cycle</figcaption>"
            f'<div class="multiples">{"".join(panels)}</div></figure>'
        )
    if curves is None:
        return '<h3>Mean cycles</h3><p class="muted">No mean cycles were stored.</p>'
    pairing = (
        "the reference's mean cycle against the mean of the candidate's cycles"
        if cycles.pairing == "mean"
        else "the mean of each recording's compared cycles"
    )
    return (
        f'<h3>Mean cycles</h3><p class="muted">The markers drawn above: {esc(pairing)}, as '
        "compared (after spatial alignment), over 0 to 100 % of the cycle.</p>"
        + _legend()
        + "".join(figures)
    )
