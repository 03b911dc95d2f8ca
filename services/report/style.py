"""The report's stylesheet, inlined into the page (no font or file is fetched)."""

from __future__ import annotations

from typing import Final

from services.report.text import TEXT_STYLES

# System fonts only: a web font would be a request, and the page makes none.
CSS: Final = """
:root { color-scheme: light; --ref: #1f5fa8; --cand: #d2552a; --ink: #1d232b; --muted: #5d6875;
  --rule: #d8dde3; --bar: #8fa3b8; --chosen: #1f5fa8; }
* { box-sizing: border-box; }
body { margin: 0; background: #fff; color: var(--ink);
  font: 14px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; }
main { max-width: 1200px; margin: 0 auto; padding: 24px 28px 48px; }
h1 { font-size: 26px; margin: 0 0 4px; }
h2 { font-size: 19px; margin: 32px 0 8px; padding-bottom: 4px;
  border-bottom: 1px solid var(--rule); }
h3 { font-size: 16px; margin: 20px 0 6px; }
code { font: 12px/1.3 ui-monospace, "DejaVu Sans Mono", monospace; }
.muted { color: var(--muted); }
dl.meta { display: grid; grid-template-columns: max-content 1fr; gap: 4px 16px; margin: 12px 0; }
dl.meta dt { font-weight: 600; }
dl.meta dd { margin: 0; }
table.indicators { border-collapse: collapse; margin: 8px 0; }
table.indicators th, table.indicators td { padding: 4px 10px; border-bottom: 1px solid var(--rule);
  text-align: left; vertical-align: top; }
table.indicators td.num { text-align: right; font-variant-numeric: tabular-nums; }
ul.warnings li { margin: 2px 0; color: #7a4b00; }
.charts { display: flex; flex-wrap: wrap; gap: 24px; }
figure { margin: 8px 0 16px; }
figcaption { font-weight: 600; margin: 4px 0; }
.multiples { display: flex; flex-wrap: wrap; gap: 8px; }
svg text { fill: var(--ink); }
svg .tick, svg .axis-label, svg .empty { fill: var(--muted); }
svg .plot { fill: #fafbfc; stroke: var(--rule); }
svg .grid { stroke: #e9edf1; stroke-width: 1; }
svg .zero { stroke: var(--muted); stroke-width: 1; }
svg polyline { fill: none; stroke-width: 1.4; stroke-linejoin: round; }
svg polyline.reference, svg line.reference { stroke: var(--ref); fill: none; stroke-width: 2; }
svg polyline.candidate, svg line.candidate { stroke: var(--cand); stroke-dasharray: 5 3;
  fill: none; stroke-width: 2; }
svg polyline.reference, svg polyline.candidate { stroke-width: 1.4; }
svg rect.bar { fill: var(--bar); }
svg rect.bar.chosen { fill: var(--chosen); }
svg rect.bar.most { fill: #2f8f4e; }
svg rect.bar.least { fill: #c0392b; }
svg .bar-value { fill: var(--muted); font-variant-numeric: tabular-nums; }
svg.timeline line.reference, svg.timeline line.candidate { stroke-width: 3; }
svg circle.peak { stroke: #fff; stroke-width: 1.5; }
svg circle.peak.legs { fill: #17817a; }
svg circle.peak.trunk { fill: #8e44ad; }
svg circle.peak.arms { fill: #d68910; }
svg polyline.statistic, svg line.statistic { stroke: var(--ink); stroke-width: 1.6; fill: none; }
svg line.threshold { stroke: #c0392b; stroke-width: 1.2; stroke-dasharray: 6 3; }
svg line.threshold.neutral { stroke: var(--muted); }
svg rect.cluster { fill: #f0b429; fill-opacity: 0.35; stroke: none; }
svg rect.cluster.neutral { fill: var(--muted); fill-opacity: 0.25; }
svg polyline.statistic.axis-x, svg line.statistic.axis-x,
  svg line.threshold.axis-x { stroke: #1f77b4; }
svg rect.cluster.axis-x { fill: #1f77b4; fill-opacity: 0.16; }
svg polyline.statistic.axis-y, svg line.statistic.axis-y,
  svg line.threshold.axis-y { stroke: #2ca02c; }
svg rect.cluster.axis-y { fill: #2ca02c; fill-opacity: 0.16; }
svg polyline.statistic.axis-z, svg line.statistic.axis-z,
  svg line.threshold.axis-z { stroke: #9467bd; }
svg rect.cluster.axis-z { fill: #9467bd; fill-opacity: 0.16; }
figure.spm { max-width: 560px; }
figure.spm figcaption { font-weight: normal; }
p.spm-reason { background: #fbf6ea; padding: 6px 10px; border-left: 3px solid #f0b429; }
table.difference tr.pooled th, table.difference tr.pooled td { font-weight: 600;
  border-bottom: 2px solid var(--rule); }
ul.columns { margin: 6px 0 12px; padding-left: 20px; color: var(--muted); }
details { margin: 8px 0; }
p.choice { background: #f2f6fa; padding: 6px 10px; border-left: 3px solid var(--ref); }
footer { margin-top: 36px; color: var(--muted); border-top: 1px solid var(--rule);
  padding-top: 8px; }
""" + "".join(
    # The charts' fonts, from the table their layout is estimated with.
    f"svg {'.' + name if name else 'text'} {{ font-size: {style.font_px:g}px;"
    f"{' font-weight: 600;' if style.bold else ''} }}\n"
    for name, style in TEXT_STYLES.items()
)
