"""The gate in front of ``/v1``: the key and the body's declared size, judged before the body.

FastAPI reads a JSON body whole before the dependencies that check the key
run, so a request without a key could make the API receive and parse 20 MB
before answering 401, while other requests waited. Here, from the headers
alone and before anything calls ``receive``:

* the key is authenticated (``api.auth.authenticate_request``: cached valid
  keys, the unknown-key limit per client address, the per-key rate limit);
* a declared ``Content-Length`` over the route's limit (``api.limits``)
  answers 413;
* a body without a declared length is counted as it arrives and stopped at
  the limit (``BodyTooLarge``, answered 413 by the problem handlers).

An answer given before the body was read leaves it unread; uvicorn discards
the rest of it and keeps the connection. The owner found here is left in the
request's state for ``require_tenant``, so nothing is looked up twice.
Pure ASGI, like the other middlewares: no task per request, bodies untouched.
"""

from __future__ import annotations

from typing import Final

from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.auth import OWNER_STATE, UnknownKeyLimiter, authenticate_request
from api.limits import BodyTooLarge, body_limit_bytes
from api.problems import Problem, problem_of
from services.settings import Settings

GUARDED_PREFIX: Final = "/v1/"


class RequestGate:
    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings
        self.unknown_keys = UnknownKeyLimiter(settings.unknown_key_limit_per_minute)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].startswith(GUARDED_PREFIX):
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        limit = body_limit_bytes(
            path=scope["path"],
            content_type=request.headers.get("content-type", "").lower(),
            settings=self.settings,
        )
        try:
            owner = await authenticate_request(request, self.unknown_keys)
            declared = request.headers.get("content-length", "")
            if declared.isdigit() and int(declared) > limit:
                raise BodyTooLarge(limit)
        except (Problem, BodyTooLarge) as refused:
            await problem_of(refused).response(request)(scope, receive, send)
            return
        scope.setdefault("state", {})[OWNER_STATE] = owner
        await self.app(scope, _counted(receive, limit), send)


def _counted(receive: Receive, limit: int) -> Receive:
    """``receive``, raising ``BodyTooLarge`` once the body has grown past ``limit``."""
    seen = 0

    async def receive_within_limit() -> Message:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > limit:
                raise BodyTooLarge(limit)
        return message

    return receive_within_limit


__all__ = ["GUARDED_PREFIX", "RequestGate"]
