"""Who is asking: the tenant behind the request's API key, and its request budget.

``Authorization: Bearer <key>``. A missing, unknown or revoked key answers
401 with ``WWW-Authenticate: Bearer`` (RFC 6750); a key sent without the
``Bearer `` scheme is told so (``bearer_scheme_missing``). The gate
(``api.gate``) authenticates from the headers, before the body is read, and
``require_tenant`` reads what it found. A key is looked up once (a
unique index) and a valid one is then remembered for ``KEY_CACHE_S`` by this
process, keyed by its hash: a client polling a comparison every few
milliseconds does not double the database's work, and a revoked key stops
working within those seconds. Unknown keys are never remembered, so a new key
works at once; they are counted per client address instead
(``UnknownKeyLimiter``), and an address past ``unknown_key_limit_per_minute``
is answered 429 without a lookup.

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
from typing import Final

from fastapi import Request
from fastapi.concurrency import run_in_threadpool
from fastapi.openapi.models import HTTPBearer as HTTPBearerModel
from fastapi.security.base import SecurityBase

from api.problems import Problem
from services.keys import KeyOwner, authenticate, hash_key

log = logging.getLogger("c3dsim.api.auth")

_REALM: Final = 'Bearer realm="c3dsim"'
_WINDOW_S: Final = 60
_RATE_KEY: Final = "c3dsim:rate:{key_id}:{window}"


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


class UnknownKeyLimiter:
    """Unknown or revoked keys per client address in a fixed one-minute window, in this process.

    Checked before the key is looked up: an address guessing keys is answered
    429 from memory, without a database query. Per process, not in Redis: the
    point is to spare the database, and a request that would need a Redis
    round trip to be refused would not be much cheaper than the lookup.
    """

    def __init__(self, limit_per_minute: int, max_addresses: int = 10_000) -> None:
        self.limit = limit_per_minute
        self.max_addresses = max_addresses
        self._window = -1
        self._failures: dict[str, int] = {}

    def _current(self, now: float) -> dict[str, int]:
        window = int(now // _WINDOW_S)
        if window != self._window:
            self._window, self._failures = window, {}
        return self._failures

    def retry_after_s(self, address: str, now: float) -> int | None:
        """Seconds until ``address`` may try again; None while it is within its limit."""
        if self.limit <= 0 or self._current(now).get(address, 0) < self.limit:
            return None
        return max(1, math.ceil((self._window + 1) * _WINDOW_S - now))

    def failed(self, address: str, now: float) -> None:
        failures = self._current(now)
        if len(failures) >= self.max_addresses and address not in failures:
            # Bounded memory under a spray of addresses: forget the oldest.
            failures.pop(next(iter(failures)))
        failures[address] = failures.get(address, 0) + 1


def presented_key(authorization: str | None) -> str:
    """The key in ``Authorization: Bearer <key>``; a 401 that says what is wrong otherwise."""
    if authorization is None or not authorization.strip():
        raise _unauthorized(
            "missing_api_key", "this endpoint needs an API key: Authorization: Bearer <key>"
        )
    scheme, _, key = authorization.strip().partition(" ")
    if scheme.lower() != "bearer":
        said = "a key without a scheme" if not key else f"the {scheme!r} scheme"
        raise _unauthorized(
            "bearer_scheme_missing",
            f"the Authorization header holds {said}; send it as "
            "Authorization: Bearer <key> (the `Bearer ` scheme is missing)",
            error="invalid_request",
        )
    key = key.strip()
    if not key:
        raise _unauthorized(
            "missing_api_key",
            "Authorization: Bearer is followed by no key; send Authorization: Bearer <key>",
            error="invalid_request",
        )
    return key


def client_address(request: Request) -> str:
    return request.client.host if request.client is not None else "unknown"


async def authenticate_request(
    request: Request, unknown_keys: UnknownKeyLimiter | None = None
) -> KeyOwner:
    """The owner of the request's key, within its rate limit; raises a 401 or 429 ``Problem``.

    Reads the headers only, so it runs before the body is received (``api.gate``).
    """
    key = presented_key(request.headers.get("authorization"))
    key_hash = hash_key(key)
    owner = _valid_keys.get(key_hash)
    if owner is None:
        address = client_address(request)
        if unknown_keys is not None:
            retry_after = unknown_keys.retry_after_s(address, time.time())
            if retry_after is not None:
                raise Problem(
                    429,
                    "too_many_invalid_keys",
                    f"more than {unknown_keys.limit} unknown or revoked API keys in a minute "
                    f"from this address; try again in {retry_after} s",
                    headers={"Retry-After": str(retry_after)},
                )
        owner = await run_in_threadpool(_lookup, request, key)
        if owner is None:
            if unknown_keys is not None:
                unknown_keys.failed(address, time.time())
            raise _unauthorized(
                "invalid_api_key", "the API key is unknown or revoked", error="invalid_token"
            )
        _valid_keys.put(key_hash, owner)
    await _within_rate_limit(request, owner)
    return owner


OWNER_STATE: Final = "key_owner"


class RequireTenant(SecurityBase):
    """The tenant whose active key the request carries; 401 otherwise.

    The gate (``api.gate``) authenticated the request before its body was read
    and left the owner in the request's state; an app built without the gate
    authenticates here.

    A security scheme itself, not a dependency on ``HTTPBearer``: the OpenAPI
    document declares the same ``HTTPBearer`` scheme, and FastAPI solves one
    dependency per request instead of two (solving one costs more than all
    this does; ``HTTPBearer`` parsed a header the gate had read already).
    """

    def __init__(self) -> None:
        self.model = HTTPBearerModel(
            description="An API key made with `c3dsim keys create --tenant NAME`."
        )
        self.scheme_name = "HTTPBearer"

    async def __call__(self, request: Request) -> uuid.UUID:
        return (await request_owner(request)).tenant_id


require_tenant = RequireTenant()


async def request_owner(request: Request) -> KeyOwner:
    """The owner of the request's key: the gate's, or authenticated now, once per request."""
    owner: KeyOwner | None = getattr(request.state, OWNER_STATE, None)
    if owner is None:
        owner = await authenticate_request(request)
        setattr(request.state, OWNER_STATE, owner)
    return owner
