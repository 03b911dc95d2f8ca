"""The paper's similarity indicators (Pearson r, MSE, RMSE) for two recordings.

``compare(reference, candidate)`` returns a ``ComparisonResult`` (the paper's
numbers, schema-1 shape; the service's own result is
``services.results.model.ComparisonResult``). ``warm_up()`` loads the compiled
kernel (numba) ahead of the first comparison and makes the process use it; until
then the kernel runs on numpy, with the same bits (``kernel``'s docstring).
"""

from services.indicators.comparison import compare
from services.indicators.errors import NoCommonMarkers, NoOverlappingSamples, NothingToCompare
from services.indicators.kernel import warm_up
from services.indicators.result import AxisIndicators, ComparisonResult, MarkerIndicators

__all__ = [
    "AxisIndicators",
    "ComparisonResult",
    "MarkerIndicators",
    "NoCommonMarkers",
    "NoOverlappingSamples",
    "NothingToCompare",
    "compare",
    "warm_up",
]
