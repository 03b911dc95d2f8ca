"""How far rounding alone can move the centred sum of a series that never moves.

Both implementations of the kernel (``kernel_numba``, ``kernel_numpy``) settle a
marker axis that never moves with this one bound, so they agree on which axes
they scan.
"""

from __future__ import annotations

from typing import TypeVar

import numpy as np

# Below this multiple of a constant series' rounding bound a centred sum is
# checked exactly; above it the series certainly moves.
FLOOR_MARGIN = 4.0
_EPS = 2.220446049250313e-16  # float64's machine epsilon, 2**-52

Number = TypeVar("Number", float, np.ndarray)


def flat_floor(count: Number, mean: Number) -> Number:
    """The largest centred sum of squares N values equal to ``mean`` can round to, with margin.

    A constant series c summed in order has |m - c| <= eps |c| (N + 3) / 4, so
    its centred sum of squares is at most N (eps |m| (N + 3) / 4)² (1 + N eps):
    not exactly 0, though the series never moves. Anything at or below a
    generous multiple of that bound is checked value by value. Scalars (the
    compiled loop) or arrays of the same shape (the numpy one), elementwise.
    """
    bound = (count + 3.0) * _EPS * abs(mean)
    return FLOOR_MARGIN * count * bound * bound
