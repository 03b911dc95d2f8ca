"""What the API returns, as typed objects.

Unknown fields are kept (``extra="allow"``), not refused: a newer service
may add to its answers, and an older client should go on reading them.
"""

from __future__ import annotations

import uuid
from datetime import datetime
from typing import Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field

# The one definition of a result, shared with the service (pydantic only, no numpy).
from services.results.legacy import read_result
from services.results.model import ComparisonResult, MarkerResult, Reason

__all__ = ["ComparisonResult", "MarkerResult", "Reason"]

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
        """The result as the typed model (schema 2; a schema-1 result stored earlier is
        read into it: per-axis values as ``[x, y, z]``, reasons as codes)."""
        return None if self.result is None else read_result(self.result)
