"""``/v1/comparisons/{id}/results``: every result a comparison has had, one per algorithm."""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final

from fastapi import APIRouter, Path
from fastapi.responses import Response
from pydantic import BaseModel, Field

from api.deps import SessionDep, TenantDep
from api.openapi import ResultJSON
from api.problems import MEDIA_TYPE, Problem
from api.stored_json import with_stored
from services.comparison_lifecycle.transitions import POOLED_COLUMNS
from services.comparison_results import get_stored_result, list_results
from services.errors import ComparisonNotFound

router = APIRouter(prefix="/v1/comparisons", tags=["comparisons"])

_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}
MEDIA_JSON: Final = "application/json"


class PooledIndicators(BaseModel):
    pearson: float | None
    mse: float | None
    rmse: float | None
    coverage: float
    frames_compared: int
    markers_compared: int


class ResultSummary(BaseModel):
    algorithm_version: str
    computed_at: datetime
    current: bool = Field(description="the newest: the comparison's own indicators are these")
    indicators: PooledIndicators
    ezc3d_version: str
    numpy_version: str
    duration_ms: float

    @classmethod
    def fields_of(cls, row: Any, *, current: bool) -> dict[str, Any]:
        """JSON-ready values of a ``ComparisonResultRow`` (or a row of its columns)."""
        return {
            "algorithm_version": row.algorithm_version,
            "computed_at": row.computed_at,
            "current": current,
            "indicators": {name: getattr(row, name) for name in POOLED_COLUMNS},
            "ezc3d_version": row.ezc3d_version,
            "numpy_version": row.numpy_version,
            "duration_ms": row.duration_ms,
        }


class ResultOut(ResultSummary):
    result: ResultJSON = Field(
        description="the full result, as `c3dsim compare --json`, as it was stored: one of an "
        "earlier algorithm version keeps its own `schema_version`"
    )


class ResultList(BaseModel):
    items: list[ResultSummary]


@router.get(
    "/{comparison_id}/results",
    response_model=ResultList,
    summary="Every result of a comparison, newest (current) first",
    responses={404: _PROBLEM},
)
def list_(comparison_id: uuid.UUID, session: SessionDep, tenant_id: TenantDep) -> ResultList:
    rows = list_results(session=session, tenant_id=tenant_id, comparison_id=comparison_id)
    if rows is None:
        raise ComparisonNotFound(comparison_id)
    return ResultList(
        items=[
            ResultSummary(**ResultSummary.fields_of(r, current=i == 0)) for i, r in enumerate(rows)
        ]
    )


@router.get(
    "/{comparison_id}/results/{algorithm_version}",
    response_model=ResultOut,
    summary="The result one algorithm version computed",
    responses={404: _PROBLEM},
)
def get(
    comparison_id: uuid.UUID,
    session: SessionDep,
    tenant_id: TenantDep,
    algorithm_version: str = Path(max_length=200, pattern="^[^\x00/]+$"),
) -> Response:
    stored = get_stored_result(
        session=session,
        tenant_id=tenant_id,
        comparison_id=comparison_id,
        algorithm_version=algorithm_version,
    )
    if stored is None:
        raise Problem(
            404,
            "result_not_found",
            f"comparison {comparison_id} has no result of algorithm version {algorithm_version!r}",
        )
    envelope = ResultSummary.fields_of(stored.row, current=stored.current)
    # As stored: a result of an earlier version keeps its own schema_version.
    return Response(with_stored(envelope, "result", stored.result_json), media_type=MEDIA_JSON)
