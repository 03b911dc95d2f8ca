"""What a batch request or run can fail with."""

from __future__ import annotations

import uuid
from collections.abc import Sequence

from services.errors import DomainError, FieldError


class BatchNotFound(DomainError):
    code = "batch_not_found"

    def __init__(self, batch_id: uuid.UUID) -> None:
        super().__init__(f"no batch {batch_id}")


class BatchTooLarge(DomainError):
    code = "batch_too_large"

    def __init__(self, count: int, limit: int, what: str) -> None:
        super().__init__(f"{what} holds {count} items; a batch takes at most {limit}")
        self.count = count
        self.limit = limit


class InvalidBatch(DomainError):
    """Items of the request that cannot be run; ``errors`` names each (``pairs.3.candidate_id``)."""

    code = "invalid_batch"

    def __init__(self, errors: Sequence[FieldError]) -> None:
        listed = "; ".join(f"{e.field}: {e.message}" for e in errors)
        super().__init__(f"the batch cannot be created: {listed}")
        self.errors = tuple(errors)


class BatchItemNotFound(DomainError):
    code = "batch_item_not_found"

    def __init__(self, item_id: uuid.UUID) -> None:
        super().__init__(f"no batch item {item_id}")
