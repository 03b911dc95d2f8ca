"""What the API returns, as typed objects.

Unknown fields are kept (``extra="allow"``), not refused: a newer service
may add to its answers, and an older client should go on reading them.
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field

ComparisonStatus = Literal["queued", "running", "succeeded", "failed"]
FINISHED: Final = frozenset({"succeeded", "failed"})


class _Model(BaseModel):
    model_config = ConfigDict(extra="allow", frozen=True)


class GapSummary(_Model):
    missing_share: float | None = None
    per_marker: list[dict[str, Any]] = Field(default_factory=list)


class Recording(_Model):
    """A stored recording: what the uploader said about it and what the file holds."""

    id: uuid.UUID
    sha256: str
    size_bytes: int
    filename: str | None = None
    subject: str | None = None
    session: str | None = None
    trial: str | None = None
    tags: list[str] = Field(default_factory=list)
    metadata: dict[str, Any] = Field(default_factory=dict)
    frames: int
    rate_hz: float
    units: str
    markers: list[str] = Field(default_factory=list)
    gap_summary: GapSummary = Field(default_factory=GapSummary)
    events: list[dict[str, Any]] = Field(default_factory=list)
    warnings: list[str] = Field(default_factory=list)
    reader: str = ""
    reader_version: str = ""
    created_at: datetime


class Upload(_Model):
    """The answer to an upload: the recording, and whether this upload stored it."""

    recording: Recording
    created: bool = Field(description="False: these bytes were stored before (200)")
    replayed: bool = Field(description="the answer of an earlier request with the same key")


class Indicators(_Model):
    """The pooled indicators a comparison's summary carries once it has succeeded."""

    pearson: float | None = None
    mse: float | None = None
    rmse: float | None = None
    coverage: float | None = None
    frames_compared: int | None = None
    markers_compared: int | None = None


class ComparisonError(_Model):
    code: str
    message: str


class AxisValues(_Model):
    pearson: float | None = None
    mse: float | None = None
    rmse: float | None = None


class MarkerResult(_Model):
    """One matched marker: r, MSE (mm²), RMSE (mm) and counted frames, with r and MSE per axis."""

    label: str
    pearson: float | None = None
    mse: float | None = None
    rmse: float | None = None
    frames: int = 0
    per_axis: dict[str, AxisValues] = Field(default_factory=dict)
    undefined: dict[str, str] = Field(default_factory=dict)


class RecordingFacts(_Model):
    frames: int | None = None
    rate_hz: float | None = None
    markers: int | None = None


class PooledIndicators(_Model):
    pearson: float | None = None
    mse: float | None = None
    rmse: float | None = None


class ComparisonResult(_Model):
    """The result JSON (as ``c3dsim compare --json``); ``Comparison.result`` keeps it raw."""

    schema_version: int = 1
    indicators: PooledIndicators = Field(default_factory=PooledIndicators)
    frames_compared: int = 0
    markers_compared: int = 0
    coverage: float | None = None
    per_axis: dict[str, AxisValues] = Field(default_factory=dict)
    per_marker: list[MarkerResult] = Field(default_factory=list)
    unmatched: dict[str, list[str]] = Field(default_factory=dict)
    set_aside: dict[str, list[dict[str, Any]]] = Field(default_factory=dict)
    warnings: list[str] = Field(default_factory=list)
    anticorrelated: bool = False
    undefined: dict[str, str] = Field(default_factory=dict)
    reference: RecordingFacts = Field(default_factory=RecordingFacts)
    candidate: RecordingFacts = Field(default_factory=RecordingFacts)


class Comparison(_Model):
    """A comparison's state; ``result`` once it has succeeded (not in list pages)."""

    id: uuid.UUID
    status: ComparisonStatus
    reference_id: uuid.UUID | None = None
    candidate_id: uuid.UUID | None = None
    reference_deleted: bool = False
    candidate_deleted: bool = False
    options: dict[str, Any] = Field(default_factory=dict)
    callback_url: str | None = None
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    algorithm_version: str | None = None
    indicators: Indicators | None = None
    error: ComparisonError | None = None
    result: dict[str, Any] | None = None

    @property
    def finished(self) -> bool:
        return self.status in FINISHED

    def parsed_result(self) -> ComparisonResult | None:
        return None if self.result is None else ComparisonResult.model_validate(self.result)
