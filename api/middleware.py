"""Request ids, one log line and the metrics per request, and the last resort against tracebacks.

Pure ASGI rather than ``BaseHTTPMiddleware``: it adds no task per request
and leaves streaming bodies (uploads in, files out) untouched. One layer for
all of it: each pure-ASGI layer wraps ``send`` and the app call again, per
request, and the request's metrics need what this one knows already (the
status the client got, the 500 made of an unhandled exception included).
"""

from __future__ import annotations

import logging
import re
import time
import uuid
from typing import Final

from starlette.datastructures import MutableHeaders
from starlette.requests import Request
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from api.metrics import PATH as METRICS_PATH
from api.metrics import HttpMetrics, route_template
from api.problems import answer_unhandled
from services.logs import log_context

log = logging.getLogger("c3dsim.api.request")

HEADER: Final = "X-Request-ID"
# A caller's id is kept only if it is short and harmless in a log line.
_ACCEPTABLE_ID: Final = re.compile(r"[A-Za-z0-9._:-]{1,128}")
# Probes and scrapes come every few seconds: their lines are DEBUG unless
# they failed (a refused scrape, say, is worth seeing).
_QUIET_PATHS: Final = frozenset({"/healthz", "/readyz", "/metrics"})


class RequestContextMiddleware:
    """The request's id, its log line and, given ``metrics``, its count and duration.

    Every HTTP request is counted but scrapes of ``/metrics`` (Prometheus
    times its scrapes already), under its route's template.
    """

    def __init__(self, app: ASGIApp, metrics: HttpMetrics | None = None) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        offered = Request(scope).headers.get(HEADER)
        request_id = offered if offered and _ACCEPTABLE_ID.fullmatch(offered) else uuid.uuid4().hex
        status = 500
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal status, started
            if message["type"] == "http.response.start":
                started = True
                status = message["status"]
                MutableHeaders(scope=message)[HEADER] = request_id
            await send(message)

        began = time.perf_counter()
        with log_context(request_id=request_id):
            try:
                await self.app(scope, receive, send_with_id)
            except Exception as exc:
                if started:
                    # Too late for a problem response; the server closes the connection.
                    log.exception("response failed after it started")
                    raise
                await answer_unhandled(Request(scope), exc)(scope, receive, send_with_id)
            finally:
                path = scope.get("path", "")
                duration_s = time.perf_counter() - began
                if self.metrics is not None and path != METRICS_PATH:
                    self.metrics.observe(
                        method=scope.get("method", ""),
                        route=route_template(scope),
                        status=status,
                        duration_s=duration_s,
                    )
                log.log(
                    logging.DEBUG if path in _QUIET_PATHS and status < 400 else logging.INFO,
                    "%s %s %s",
                    scope.get("method"),
                    path,
                    status,
                    extra={
                        "method": scope.get("method"),
                        "path": path,
                        "status": status,
                        "duration_ms": round(duration_s * 1000.0, 2),
                    },
                )
