"""When to ask again: exponential backoff with full jitter, at least what Retry-After says."""

from __future__ import annotations

import random
from dataclasses import dataclass
from typing import Final

import httpx

# Timeouts and network failures (refused, reset, a connection closed mid-answer).
# Not UnsupportedProtocol or LocalProtocolError: those are the caller's mistakes.
RETRIED_TRANSPORT_ERRORS: Final = (
    httpx.TimeoutException,
    httpx.NetworkError,
    httpx.RemoteProtocolError,
)


@dataclass(frozen=True, slots=True)
class Backoff:
    """Delay before retry ``attempt`` (0-based): uniform in [0, min(cap, base * 2**attempt)].

    Full jitter (rather than a fixed schedule) keeps many clients that failed
    together (an ingest's threads, a lab's scripts) from retrying together.
    A ``Retry-After`` from the server is honoured as a floor, up to
    ``max_retry_after_s``: a server asking for longer is treated as down.
    """

    base_s: float = 0.5
    cap_s: float = 20.0
    max_retry_after_s: float = 120.0

    def delay_s(
        self, attempt: int, *, retry_after_s: float | None = None, rng: random.Random | None = None
    ) -> float:
        ceiling = min(self.cap_s, self.base_s * 2.0**attempt)
        jittered = (rng or random).uniform(0.0, ceiling)
        if retry_after_s is None:
            return jittered
        return max(min(retry_after_s, self.max_retry_after_s), jittered)
