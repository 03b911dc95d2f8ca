"""Who is asking: the tenant behind the request's API key, and its request budget.

``Authorization: Bearer <key>``. A missing, unknown or revoked key answers
401 with ``WWW-Authenticate: Bearer`` (RFC 6750). A key is looked up once (a
unique index) and a valid one is then remembered for ``KEY_CACHE_S`` by this
process, keyed by its hash: a client polling a comparison every few
milliseconds does not double the database's work, and a revoked key stops
working within those seconds. Unknown keys are never remembered, so a new key
works at once.

With ``rate_limit_per_minute`` set, each key gets that many requests per
minute (a fixed window counted in Redis); one more answers 429 with
``Retry-After``. If Redis cannot be reached the limit is not enforced: the
API keeps serving (comparisons are accepted without Redis too).
"""

from __future__ import annotations

import logging
import math
import time
import uuid
from typing import Annotated, Final

from fastapi import Depends, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from api.problems import Problem
from services.keys import KeyOwner, authenticate, hash_key

log = logging.getLogger("c3dsim.api.auth")

_REALM: Final = 'Bearer realm="c3dsim"'
_WINDOW_S: Final = 60
_RATE_KEY: Final = "c3dsim:rate:{key_id}:{window}"

bearer = HTTPBearer(
    auto_error=False,
    description="An API key made with `c3dsim keys create --tenant NAME`.",
)


def _unauthorized(code: str, detail: str, error: str | None = None) -> Problem:
    challenge = _REALM if error is None else f'{_REALM}, error="{error}"'
    return Problem(401, code, detail, headers={"WWW-Authenticate": challenge})


class _ValidKeys:
    """Valid keys seen in the last ``ttl_s``, by hash; bounded, cleared when full."""

    def __init__(self, ttl_s: float, max_entries: int = 10_000) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._seen: dict[str, tuple[float, KeyOwner]] = {}

    def get(self, key_hash: str) -> KeyOwner | None:
        entry = self._seen.get(key_hash)
        if entry is None or entry[0] < time.monotonic():
            return None
        return entry[1]

    def put(self, key_hash: str, owner: KeyOwner) -> None:
        if len(self._seen) >= self.max_entries:
            self._seen.clear()
        self._seen[key_hash] = (time.monotonic() + self.ttl_s, owner)


KEY_CACHE_S: Final = 2.0
_valid_keys = _ValidKeys(KEY_CACHE_S)


def _lookup(request: Request, key: str) -> KeyOwner | None:
    with request.app.state.services.session_factory() as session:
        owner = authenticate(session=session, key=key)
        session.commit()  # last_used_at, now and then
        return owner


async def _owner(request: Request, key: str) -> KeyOwner | None:
    key_hash = hash_key(key)
    owner = _valid_keys.get(key_hash)
    if owner is None:
        owner = await run_in_threadpool(_lookup, request, key)
        if owner is not None:
            _valid_keys.put(key_hash, owner)
    return owner


async def _within_rate_limit(request: Request, owner: KeyOwner) -> None:
    services = request.app.state.services
    limit: int = services.settings.rate_limit_per_minute
    if limit <= 0:
        return
    now = time.time()
    window = int(now // _WINDOW_S)
    counter = _RATE_KEY.format(key_id=owner.key_id, window=window)
    try:
        async with services.redis.pipeline(transaction=True) as pipe:
            pipe.incr(counter)
            pipe.expire(counter, _WINDOW_S + 1)
            count, _ = await pipe.execute()
    except Exception as exc:
        log.warning("rate limit not checked: %s", type(exc).__name__)
        return
    if int(count) > limit:
        retry_after = max(1, math.ceil((window + 1) * _WINDOW_S - now))
        raise Problem(
            429,
            "rate_limited",
            f"more than {limit} requests in a minute with this API key; "
            f"try again in {retry_after} s",
            headers={"Retry-After": str(retry_after)},
        )


async def require_tenant(
    request: Request,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(bearer)],
) -> uuid.UUID:
    """The tenant whose active key the request carries; 401 otherwise."""
    if credentials is None:
        raise _unauthorized(
            "missing_api_key", "this endpoint needs an API key: Authorization: Bearer <key>"
        )
    owner = await _owner(request, credentials.credentials)
    if owner is None:
        raise _unauthorized(
            "invalid_api_key", "the API key is unknown or revoked", error="invalid_token"
        )
    await _within_rate_limit(request, owner)
    return owner.tenant_id
