"""A report page built in process, as the API builds it, from two recordings and options."""

from __future__ import annotations

import uuid
from datetime import UTC, datetime
from typing import Any

from services.analysis.pipeline import Analysis, analyse_with_curves
from services.c3d.recording import Recording
from services.options import parse_options
from services.report.data import RecordingInfo, ReportInput
from services.report.markers import choose_markers
from services.report.page import Links, render_report
from services.report.trajectories import aligned_traces

LINKS = Links(result="/v1/comparisons/c", csv="/v1/comparisons/c/markers.csv", report="/r")
WHEN = datetime(2026, 12, 17, 12, 0, tzinfo=UTC)


def render(
    reference: Recording,
    candidate: Recording,
    options: dict[str, Any],
    markers: str | None = None,
    *,
    reference_info: RecordingInfo | None = None,
    candidate_info: RecordingInfo | None = None,
) -> tuple[str, Analysis]:
    """The page of ``analyse_with_curves(reference, candidate, options)`` and that analysis.

    ``reference_info``/``candidate_info``: what the page says of each recording
    (default: ``reference.c3d`` and ``candidate.c3d``, no subject).
    """
    analysis = analyse_with_curves(reference, candidate, parse_options(options))
    result = analysis.result
    choice = choose_markers(result.per_marker, markers)
    traces = aligned_traces(reference, candidate, result, parse_options(options), choice.labels)
    source = ReportInput(
        comparison_id=uuid.UUID(int=14),
        created_at=WHEN,
        computed_at=WHEN,
        algorithm_version=result.algorithm_version,
        options=options,
        result=result,
        stored_result=result.to_dict(),
        reference=reference_info or RecordingInfo(uuid.UUID(int=1), filename="reference.c3d"),
        candidate=candidate_info or RecordingInfo(uuid.UUID(int=2), filename="candidate.c3d"),
    )
    return render_report(source, choice, traces, None, LINKS, analysis.curves), analysis
