"""A typed Python client of the c3dsim service, for a lab's own scripts.

from client import C3DSimClient

with C3DSimClient("http://127.0.0.1:8000", api_key) as c3dsim:
    reference = c3dsim.upload_recording("anna/2026-12-01/trial01.c3d", {"subject": "anna"})
    candidate = c3dsim.upload_recording("anna/2026-12-01/trial02.c3d", {"subject": "anna"})
    comparison = c3dsim.create_comparison(reference.id, candidate.id)
    comparison = c3dsim.wait_for_comparison(comparison.id, timeout_s=120)
    result = c3dsim.get_result(comparison.id)
    print(result.indicators.pearson, [m.label for m in result.per_marker])
"""

from client.client import C3DSimClient
from client.errors import (
    ApiError,
    ClientError,
    ComparisonFailed,
    ComparisonNotFinished,
    TransportError,
    WaitTimeout,
)
from client.models import (
    Comparison,
    ComparisonError,
    ComparisonResult,
    Indicators,
    MarkerResult,
    Reason,
    Recording,
    Upload,
)
from client.retry import Backoff

__all__ = [
    "ApiError",
    "Backoff",
    "C3DSimClient",
    "ClientError",
    "Comparison",
    "ComparisonError",
    "ComparisonFailed",
    "ComparisonNotFinished",
    "ComparisonResult",
    "Indicators",
    "MarkerResult",
    "Reason",
    "Recording",
    "TransportError",
    "Upload",
    "WaitTimeout",
]
