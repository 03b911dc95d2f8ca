"""What a C3D backend hands over: stored values and parameters, nothing interpreted yet.

Each reader (ezc3d, the pure-Python fallback) fills a ``RawC3D``; everything that
turns those values into a ``Recording`` (labels, units, gaps, events) lives in
``build.py`` so that both readers get exactly the same treatment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

ParamValue = list[str] | np.ndarray


@dataclass(frozen=True, slots=True, eq=False)
class RawC3D:
    points: np.ndarray  # (frames, points, 3) float64 in the file's units, NaN where residual < 0
    rate_hz: float
    first_frame: int  # the header's 1-based number of the first stored frame
    processor: str  # "intel" | "dec" | "mips"
    storage: str  # "integer" | "float"
    analog_channels: int
    analog_rate_hz: float
    reader: str
    reader_version: str
    params: dict[str, dict[str, ParamValue]] = field(default_factory=dict)

    def strings(self, group: str, name: str) -> list[str] | None:
        """A character parameter as a list of right-trimmed strings, or None if absent."""
        value = self.params.get(group, {}).get(name)
        if value is None:
            return None
        if isinstance(value, np.ndarray):
            return [_text(str(v)) for v in value.ravel()]
        return [_text(v).rstrip() for v in value]

    def numbers(self, group: str, name: str) -> np.ndarray | None:
        """A numeric parameter as a flat float64 array, or None if absent or not numeric."""
        value = self.params.get(group, {}).get(name)
        if not isinstance(value, np.ndarray) or value.dtype.kind not in "iuf":
            return None
        return np.asarray(value, dtype=np.float64).ravel()

    def first_number(self, group: str, name: str) -> float | None:
        values = self.numbers(group, name)
        if values is None or values.size == 0:
            return None
        return float(values[0])


def _text(stored: str) -> str:
    """``stored`` as text that JSON, UTF-8 and PostgreSQL all accept.

    Bytes that are not UTF-8 reach Python as lone surrogates (ezc3d's strings
    are decoded with ``surrogateescape``): they become U+FFFD. NUL characters,
    which PostgreSQL text and JSONB refuse, are dropped.
    """
    try:
        text = stored.encode("utf-8", "surrogateescape").decode("utf-8", "replace")
    except UnicodeEncodeError:
        text = stored.encode("utf-8", "replace").decode("utf-8")
    return text.replace("\x00", "")
