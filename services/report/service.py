"""Building a comparison's report page and CSV: the operations the API calls."""

from __future__ import annotations

import logging
import uuid

from sqlalchemy.orm import Session

from services.comparison_results import read_curves
from services.indicators.errors import NothingToCompare
from services.options import parse_options
from services.report.data import ReportInput, load_recording, load_report_input
from services.report.markers import choose_markers, markers_csv
from services.report.page import Links, render_report
from services.report.trajectories import Traces, aligned_traces
from services.storage.blobs import BlobStore

log = logging.getLogger("c3dsim.report")


def report_page(*, source: ReportInput, blobs: BlobStore, markers: str | None, links: Links) -> str:
    """The report's HTML; ``markers`` a comma-separated list of labels, or None for the default.

    ``source`` comes from ``load_report_input`` (the database is done with by
    then: reading the arrays and drawing hold no connection). Raises
    ``UnknownMarkers`` before any blob is read.
    """
    choice = choose_markers(source.result.per_marker, markers)
    traces, missing = _traces(blobs, source, choice.labels)
    curves = None
    if source.result.cycles is not None:
        curves = read_curves(
            blobs=blobs,
            comparison_id=source.comparison_id,
            algorithm_version=source.algorithm_version,
            result=source.stored_result,
        )
    return render_report(source, choice, traces, missing, links, curves)


def report_csv(*, session: Session, tenant_id: uuid.UUID, comparison_id: uuid.UUID) -> str:
    """The per-marker CSV. Raises ``ComparisonNotFound`` and ``ComparisonNotSucceeded``."""
    source = load_report_input(session=session, tenant_id=tenant_id, comparison_id=comparison_id)
    return markers_csv(source.result.per_marker)


def _traces(
    blobs: BlobStore, source: ReportInput, labels: tuple[str, ...]
) -> tuple[Traces | None, str | None]:
    reference, why_not = load_recording(blobs, source.reference)
    if reference is None:
        return None, f"the reference recording {why_not}."
    candidate, why_not = load_recording(blobs, source.candidate)
    if candidate is None:
        return None, f"the candidate recording {why_not}."
    try:
        traces = aligned_traces(
            reference, candidate, source.result, parse_options(source.options), labels
        )
    except (NothingToCompare, KeyError) as exc:
        # The comparison succeeded on these arrays, so this is a result written
        # by another version of the pairing: the numbers stand, the drawing goes.
        log.warning(
            "report: trajectories could not be paired",
            extra={"comparison_id": str(source.comparison_id), "error": repr(exc)},
        )
        return None, "the stored recordings no longer pair as the comparison paired them."
    return traces, None
