"""The paper's similarity indicators (Pearson r, MSE, RMSE) for two recordings.

``compare(reference, candidate)`` returns a ``ComparisonResult``; its
``to_dict()`` is the JSON the API returns. ``warm_up()`` compiles the numba
kernel ahead of the first comparison.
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
