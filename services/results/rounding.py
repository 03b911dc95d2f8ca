"""Numbers of the result to 12 significant digits: enough for any measurement, not 17."""

from __future__ import annotations

import math
from typing import Final

import numpy as np

SIGNIFICANT_DIGITS: Final = 12


def significant(values: np.ndarray, digits: int = SIGNIFICANT_DIGITS) -> list[float | None]:
    """``values`` rounded to ``digits`` significant digits, NaN and inf as None.

    Vectorised: x = k 10^-n with k = rint(x 10^n); dividing the integer k by
    10^n (both exact doubles for n <= 22) gives the double nearest k 10^-n,
    whose shortest repr has at most ``digits`` digits.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    finite = np.isfinite(x)
    out = x.copy()
    nonzero = finite & (x != 0.0)
    if nonzero.any():
        v = x[nonzero]
        exponent = np.floor(np.log10(np.abs(v))).astype(np.int64)
        n = digits - 1 - exponent
        small = (n >= 0) & (n <= 22)
        rounded = v.copy()
        scale = 10.0 ** n[small].astype(np.float64)
        rounded[small] = np.rint(v[small] * scale) / scale
        big = (n < 0) & (n >= -22)
        scale_big = 10.0 ** (-n[big]).astype(np.float64)
        rounded[big] = np.rint(v[big] / scale_big) * scale_big
        out[nonzero] = rounded
    found: list[float | None] = list(out.tolist())
    if not finite.all():
        for i in np.flatnonzero(~finite).tolist():
            found[i] = None
    return found


def significant_one(value: float | None) -> float | None:
    """One number as ``significant`` rounds it."""
    if value is None or not math.isfinite(value):
        return None
    return significant(np.array([value]))[0]
