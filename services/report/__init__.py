"""A comparison's results for people: one self-contained HTML page, and a per-marker CSV.

``load_report_input`` reads a succeeded comparison's result and recordings'
details; ``report_page`` builds the page (header, indicators, warnings, per-marker bars,
trajectories of chosen markers, the rowing strokes with ``rowing``
(``services.report.rowing``), per cycle when cycles were compared, the SPM charts
with ``spm`` (``services.report.spm``) and the decomposition table
(``services.report.difference``)) from the stored result, its curves and the two
recordings' parsed arrays; ``report_csv`` the per-marker table. Charts are
hand-written inline SVG (``services.report.svg``, ``services.report.bars``), laid
out from the font's widths (``services.report.text``).
"""

from services.report.data import ReportInput, load_report_input
from services.report.errors import ComparisonNotSucceeded, UnknownMarkers
from services.report.markers import CSV_COLUMNS, choose_markers, least_similar, markers_csv
from services.report.page import Links, render_report
from services.report.service import report_csv, report_page

__all__ = [
    "CSV_COLUMNS",
    "ComparisonNotSucceeded",
    "Links",
    "ReportInput",
    "UnknownMarkers",
    "choose_markers",
    "least_similar",
    "load_report_input",
    "markers_csv",
    "render_report",
    "report_csv",
    "report_page",
]
