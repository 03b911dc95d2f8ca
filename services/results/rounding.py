"""Numbers of the result to 12 significant digits: enough for any measurement, not 17."""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import Any, Final

import numpy as np

SIGNIFICANT_DIGITS: Final = 12
# Below this many numbers, formatting them one by one is faster (measured: even at 64).
_FORMATTED_BELOW: Final = 48


def significant(values: np.ndarray, digits: int = SIGNIFICANT_DIGITS) -> list[float | None]:
    """``values`` rounded to ``digits`` significant digits (as ``float(f"{x:.12g}")``), NaN and
    inf as None.

    Vectorised: x = k 10^-n with k = rint(x 10^n); dividing the integer k by
    10^n (both exact doubles for 0 <= n <= 22) gives the double nearest k 10^-n,
    whose shortest repr has at most ``digits`` digits. The few values this
    cannot settle exactly (a product within rounding of a half, or an n out of
    that range) are formatted one by one.
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    if x.size < _FORMATTED_BELOW:
        # A few numbers (a mirror's four r, the coverage): formatting each costs 0.5 us,
        # the vectorised rounding's numpy calls 20 us whatever the count.
        return [float(f"{v:.{digits}g}") if math.isfinite(v) else None for v in x.tolist()]
    finite = np.isfinite(x)
    out = x.copy()
    nonzero = finite & (x != 0.0)
    exact = np.ones(len(x), dtype=bool)
    if nonzero.any():
        v = x[nonzero]
        exponent = np.floor(np.log10(np.abs(v))).astype(np.int64)
        n = digits - 1 - exponent
        fits = (n >= 0) & (n <= 22)
        scaled = v * 10.0 ** np.where(fits, n, 0).astype(np.float64)
        k = np.rint(scaled)
        # A product this close to a half may have been rounded across it.
        settled = fits & (np.abs(np.abs(scaled - np.trunc(scaled)) - 0.5) > 1e-6)
        rounded = np.where(settled, k / 10.0 ** np.where(fits, n, 0).astype(np.float64), v)
        out[nonzero] = rounded
        exact[np.flatnonzero(nonzero)[~settled]] = False
    found: list[float | None] = list(out.tolist())
    for i in np.flatnonzero(~exact).tolist():
        found[i] = float(f"{x[i]:.{digits}g}")
    if not finite.all():
        for i in np.flatnonzero(~finite).tolist():
            found[i] = None
    return found


def significant_one(value: float | None) -> float | None:
    """One number as ``significant`` rounds it."""
    if value is None or not math.isfinite(value):
        return None
    return significant(np.array([value]))[0]


def significant_within(value: Any) -> Any:
    """A JSON-ready structure (dicts, lists) with each float as ``significant`` rounds it.

    One vectorised call for every float of the structure, not one per float: the
    per-call overhead of ``significant`` is most of its cost on a single number
    (a decomposition of 50 markers holds hundreds). Rounding is elementwise, so
    the numbers are those of ``significant_one`` on each. Other values (ints,
    bools, strings, None, tuples) are kept as they are; dicts and lists are copies.
    """
    floats: list[float] = []
    _collect_floats(value, floats)
    rounded = iter(significant(np.array(floats, dtype=np.float64)) if floats else ())
    return _with_floats(value, rounded)


def _collect_floats(value: Any, into: list[float]) -> None:
    if isinstance(value, dict):
        for item in value.values():
            _collect_floats(item, into)
    elif isinstance(value, list):
        for item in value:
            _collect_floats(item, into)
    elif isinstance(value, float):
        into.append(value)


def _with_floats(value: Any, rounded: Iterator[float | None]) -> Any:
    if isinstance(value, dict):
        return {key: _with_floats(item, rounded) for key, item in value.items()}
    if isinstance(value, list):
        return [_with_floats(item, rounded) for item in value]
    if isinstance(value, float):
        return next(rounded)
    return value
