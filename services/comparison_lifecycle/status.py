"""The statuses a comparison (and a batch item, which takes its comparison's) can have."""

from __future__ import annotations

from enum import StrEnum
from typing import Final


class ComparisonStatus(StrEnum):
    """Stored as its value (the column is text, checked by a constraint that lists them)."""

    QUEUED = "queued"  # waiting for a worker (or for the sweeper to publish it again)
    RUNNING = "running"  # claimed by a worker; left so if the worker died
    SUCCEEDED = "succeeded"  # has a result of its algorithm version
    FAILED = "failed"  # error_code and error_message say why


# Claimable: running too, since a row left running means its worker died (the
# task was redelivered or re-published); the claim is one guarded UPDATE.
CLAIMABLE: Final = (ComparisonStatus.QUEUED, ComparisonStatus.RUNNING)
OPEN: Final = CLAIMABLE
FINAL: Final = (ComparisonStatus.SUCCEEDED, ComparisonStatus.FAILED)
