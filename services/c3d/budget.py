"""How long a file may take to parse: in proportion to its size, within bounds.

A valid C3D file parses at about 30 ms/MB plus 50 ms here (measured on the
corpus; ``benchmarks/bench_parse_fairness.py`` prints the fit), so a fixed 30 s
limit lets a small hostile file hold a reader 100 times longer than any valid
file of its size could need. The budget is ``floor_s + s_per_mb * MB``, at most
``ceiling_s``; both readers (ezc3d and the fallback's retry) share it.
"""

from __future__ import annotations

from dataclasses import dataclass

from services.settings import Settings


@dataclass(frozen=True, slots=True)
class ParseBudget:
    floor_s: float
    s_per_mb: float
    ceiling_s: float

    def __post_init__(self) -> None:
        if self.floor_s <= 0 or self.ceiling_s <= 0 or self.s_per_mb < 0:
            raise ValueError("a parse budget needs a positive floor and ceiling")

    @classmethod
    def from_settings(cls, settings: Settings) -> ParseBudget:
        return cls(
            floor_s=settings.parse_floor_s,
            s_per_mb=settings.parse_s_per_mb,
            ceiling_s=settings.parse_timeout_s,
        )

    def for_size(self, size_bytes: int) -> float:
        """Seconds allowed for a file of ``size_bytes``: min(ceiling, floor + s_per_mb * MB)."""
        return min(self.ceiling_s, self.floor_s + self.s_per_mb * max(size_bytes, 0) / 2**20)
