"""The ``batch.completed`` event: sent once, by the item that ends the batch."""

from __future__ import annotations

from typing import Any, Final

from services.db.models import utcnow
from services.db.models_batches import BatchRow

BATCH_COMPLETED: Final = "batch.completed"


def completed_event(batch: BatchRow, *, public_url: str | None = None) -> dict[str, Any]:
    """The ``batch.completed`` payload: the batch's final counts and where to read it."""
    path = f"/v1/batches/{batch.id}"
    finished = batch.finished_at or utcnow()
    return {
        "type": BATCH_COMPLETED,
        "timestamp": finished.isoformat().replace("+00:00", "Z"),
        "data": {
            "batch_id": str(batch.id),
            "kind": batch.kind,
            "total": batch.total,
            "succeeded": batch.succeeded,
            "failed": batch.failed,
            "url": public_url.rstrip("/") + path if public_url else path,
        },
    }
