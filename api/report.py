"""``/v1/comparisons/{id}/report`` and ``/markers.csv``: a comparison's results for people.

The same rules as ``GET /v1/comparisons/{id}``: the key's tenant only (another
tenant's id is 404, as an unknown one). A comparison without a result
(queued, running, failed) answers 409, naming its status.
"""

from __future__ import annotations

import uuid
from typing import Annotated, Any, Final

from fastapi import APIRouter, Query
from fastapi.responses import HTMLResponse, Response

from api.deps import ServicesDep, SessionDep, TenantDep
from api.problems import MEDIA_TYPE, Problem, field_error
from services.report import (
    ComparisonNotSucceeded,
    Links,
    UnknownMarkers,
    load_report_input,
    report_csv,
    report_page,
)
from services.report.page import CSP

router = APIRouter(prefix="/v1/comparisons", tags=["reports"])

_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}
_RESPONSES: Final[dict[int | str, dict[str, Any]]] = {
    404: _PROBLEM,
    409: {**_PROBLEM, "description": "the comparison has not succeeded (its status is named)"},
}
# The page names subjects and files: no shared cache keeps it, no referrer carries its URL.
_PAGE_HEADERS: Final = {
    "Content-Security-Policy": CSP,
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "private, no-store",
}


def _not_succeeded(exc: ComparisonNotSucceeded) -> Problem:
    return Problem(
        409,
        exc.code,
        exc.message,
        title="The comparison has no result",
        extensions={"comparison_status": exc.status},
    )


def _links(services: ServicesDep, comparison_id: uuid.UUID) -> Links:
    base = (services.settings.public_url or "").rstrip("/")
    path = f"{base}/v1/comparisons/{comparison_id}"
    return Links(result=path, csv=f"{path}/markers.csv", report=f"{path}/report")


@router.get(
    "/{comparison_id}/report",
    response_class=HTMLResponse,
    summary="A comparison's report: one self-contained HTML page",
    description="The indicators with their units and meaning, the warnings, per-marker r (as "
    "1 - r on a log scale) and RMSE as bars, the trajectories of chosen markers (reference "
    "over candidate, x, y and z), per cycle when cycles were compared, the SPM statistic of "
    "the chosen markers with its threshold and clusters (option `spm`), and each marker's "
    "difference decomposed (offset, gain, timing, shape). Inline SVG and CSS only: the page "
    "fetches nothing and needs no script. `markers` picks the markers drawn (comma-separated "
    "labels); by default the 3 least similar by r.",
    responses={**_RESPONSES, 422: _PROBLEM},
)
def report(
    comparison_id: uuid.UUID,
    services: ServicesDep,
    tenant_id: TenantDep,
    markers: Annotated[
        str | None,
        Query(max_length=4000, pattern="^[^\x00]*$", description="e.g. `LASI,RASI`"),
    ] = None,
) -> HTMLResponse:
    try:
        # Its own short session: reading the arrays and drawing need no connection.
        with services.session_factory() as session:
            source = load_report_input(
                session=session, tenant_id=tenant_id, comparison_id=comparison_id
            )
        page = report_page(
            source=source,
            blobs=services.blobs,
            markers=markers,
            links=_links(services, comparison_id),
        )
    except ComparisonNotSucceeded as exc:
        raise _not_succeeded(exc) from None
    except UnknownMarkers as exc:
        problem = field_error("markers", exc.message, location="query", code=exc.code)
        problem.extensions["unknown"] = list(exc.unknown)
        raise problem from None
    return HTMLResponse(page, headers=_PAGE_HEADERS)


@router.get(
    "/{comparison_id}/markers.csv",
    response_class=Response,
    summary="A comparison's per-marker results as CSV",
    description="One row per compared marker: label, pearson, mse, rmse, mae, rmse_pct_rom, "
    "cmc, a1, a0, r2 (the linear fit), frames, then per axis (`x_pearson`, `x_mse`, ...). "
    "Numbers in full precision; an undefined value is an empty cell.",
    responses={**_RESPONSES, 200: {"content": {"text/csv": {}}}},
)
def markers_csv(comparison_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep) -> Response:
    try:
        text = report_csv(session=session, tenant_id=tenant_id, comparison_id=comparison_id)
    except ComparisonNotSucceeded as exc:
        raise _not_succeeded(exc) from None
    return Response(
        text,
        media_type="text/csv; charset=utf-8",
        headers={
            "Content-Disposition": f'attachment; filename="comparison-{comparison_id}-markers.csv"',
            "Cache-Control": "private, no-store",
        },
    )
