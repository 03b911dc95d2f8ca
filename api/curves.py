"""``/v1/comparisons/{id}/curves``: the bulky arrays kept out of the result.

Each recording's mean cycle per marker (cycles mode), the full DTW path
(time mode ``dtw``), each rowing stroke's values and each marker's SPM statistic
(the ``spm`` option), as JSON (coordinates to 0.01 mm) or, with
``?format=npz``, as the stored float32 ``.npz`` itself. 404 (problem+json)
for an unknown comparison and for one whose result has no curves.
"""

from __future__ import annotations

import uuid
from typing import Annotated, Any, Final, Literal

from fastapi import APIRouter, Query
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field

from api.deps import AppServices, ServicesDep, TenantDep
from api.problems import MEDIA_TYPE, Problem
from services.comparison_results import get_curves
from services.results.curves import Curves

router = APIRouter(prefix="/v1/comparisons", tags=["comparisons"])

_PROBLEM: Final[dict[str, Any]] = {"content": {MEDIA_TYPE: {}}}
NPZ_MEDIA_TYPE: Final = "application/x-npz"


class MeanCycles(BaseModel):
    points: int
    reference: dict[str, list[list[float | None]]] = Field(description="label -> [[x, y, z]...]")
    candidate: dict[str, list[list[float | None]]]


class DtwPathPoints(BaseModel):
    reference_frames: list[int]
    candidate_frames: list[int]


class RowingStrokeValues(BaseModel):
    reference: dict[str, list[float | None]] = Field(
        description="column (rate_spm, drive_s, length_mm, legs_pct...) -> one value per stroke"
    )
    candidate: dict[str, list[float | None]]


class SpmStatistic(BaseModel):
    statistic: Literal["T2", "t"] = Field(description="hotellings2: T²; ttest2: t per axis")
    points: int = Field(description="0 % at the first point, 100 % at the last")
    markers: dict[str, list[float | None] | list[list[float | None]]] = Field(
        description="label -> T² per point, or [x, y, z] t per point; null: not tested"
    )


class CurvesOut(BaseModel):
    labels: list[str] = Field(description="the markers, in the result's per_marker order")
    mean_cycle: MeanCycles | None = Field(description="mm, after spatial alignment")
    dtw_path: DtwPathPoints | None = Field(description="frames from each window's first")
    rowing_strokes: RowingStrokeValues | None = Field(
        default=None, description="rowing: each stroke's values; frames as compared"
    )
    spm_statistic: SpmStatistic | None = Field(
        default=None, description="spm: each marker's statistic curve (the result's spm)"
    )


def _load(services: AppServices, tenant_id: uuid.UUID, comparison_id: uuid.UUID) -> Curves:
    with services.session_factory() as session:
        curves = get_curves(
            session=session,
            blobs=services.blobs,
            tenant_id=tenant_id,
            comparison_id=comparison_id,
        )
    if curves is None:
        raise Problem(
            404,
            "no_curves",
            "this comparison has no curves: it has no result yet, or compared no cycles "
            "and no DTW path",
            title="No curves",
        )
    return curves


@router.get(
    "/{comparison_id}/curves",
    response_model=CurvesOut,
    summary="A comparison's curves: mean cycles and DTW path",
    description="What the result leaves out: each recording's mean cycle per marker (cycles "
    "mode), the DTW path's frame pairs (time mode `dtw`), each rowing stroke's values "
    "(`rowing`) and each marker's SPM statistic curve (`spm`). `format=npz` sends the "
    "stored float32 (rowing: float64) "
    "arrays as a NumPy `.npz` (`numpy.load(..., allow_pickle=False)`). 404 when the "
    "comparison has no result or its result has no curves (the result's `curves` says which).",
    responses={
        200: {"content": {NPZ_MEDIA_TYPE: {}}},
        404: _PROBLEM,
    },
)
async def curves(
    comparison_id: uuid.UUID,
    services: ServicesDep,
    tenant_id: TenantDep,
    format: Annotated[Literal["json", "npz"], Query(description="json or npz")] = "json",
) -> Response:
    found = await run_in_threadpool(_load, services, tenant_id, comparison_id)
    if format == "npz":
        return Response(found.to_bytes(), media_type=NPZ_MEDIA_TYPE)
    return JSONResponse(found.to_json())
