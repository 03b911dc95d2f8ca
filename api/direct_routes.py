"""Routes whose common request is answered without FastAPI's per-request dependency solving.

FastAPI solves an endpoint's dependency tree for every request: for each
dependency and parameter it recomputes cache keys, scope checks and whether
an annotation is a sequence, and validates each parameter through pydantic.
For ``POST /v1/comparisons`` and ``GET /v1/comparisons/{id}``, the requests a
client sends for every comparison, that cost more of the API's CPU than the
endpoints themselves (the statement, the Redis call and the JSON together).

A direct route keeps everything FastAPI knows of the endpoint (its
parameters, its OpenAPI operation, its routing and exception handling) and
adds a *direct handler*: a function of the request that calls the endpoint
with its arguments read by hand, exactly as FastAPI would have found them, or
returns None to let FastAPI handle the request as before. A direct handler
takes only what it can read without doubt (a path parameter in its canonical
form, a header as sent): anything else, an invalid value FastAPI answers 422
to, say, goes the usual way and gets the usual answer. So does every request
while the app has dependency overrides (tests).
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Coroutine
from typing import Any, ClassVar, TypeVar

from fastapi import Request, Response
from fastapi.routing import APIRoute, APIRouter

DirectHandler = Callable[[Request], Awaitable[Response | None]]
Endpoint = TypeVar("Endpoint", bound=Callable[..., Any])


class DirectRoute(APIRoute):
    """An ``APIRoute`` that tries its class's ``direct`` handler before FastAPI's own."""

    direct: ClassVar[DirectHandler]

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        solved = super().get_route_handler()
        direct = type(self).direct

        async def handler(request: Request) -> Response:
            # Overrides replace dependencies the direct handler would not know of.
            if not getattr(request.app, "dependency_overrides", None):
                response = await direct(request)
                if response is not None:
                    return response
            return await solved(request)

        return handler


def direct_route(
    router: APIRouter, path: str, *, methods: list[str], direct: DirectHandler, **options: Any
) -> Callable[[Endpoint], Endpoint]:
    """``router.api_route(path, methods=..., **options)`` for an endpoint with a direct handler.

    The route is added as ``@router.get``/``@router.post`` add it (same
    place, same options, so the same OpenAPI operation).
    """
    route_class = type(
        f"DirectRoute_{getattr(direct, '__name__', 'handler')}",
        (DirectRoute,),
        {"direct": staticmethod(direct)},
    )

    def decorator(endpoint: Endpoint) -> Endpoint:
        router.add_api_route(
            path, endpoint, methods=methods, route_class_override=route_class, **options
        )
        return endpoint

    return decorator


__all__ = ["DirectHandler", "DirectRoute", "direct_route"]
