"""``GET /metrics``: Prometheus's text format, for the API process and the shared stores.

Two kinds of series:

* This process's own: ``c3dsim_http_requests_total{method, route, status}``,
  ``c3dsim_http_request_duration_seconds{method, route}``, and the client
  library's ``process_*`` / ``python_*``. ``route`` is the route's template
  (``/v1/comparisons/{comparison_id}``), never the raw path, and
  ``unmatched`` for a path no route knows, so that clients cannot create
  series. Scrapes of ``/metrics`` itself are not counted (Prometheus times
  its scrapes already); the health probes are, since a 503 from ``/readyz``
  is worth a graph. Several API processes keep separate counts: scrape each
  (one target per process or container) and sum in PromQL.
* The service's, read from Redis and PostgreSQL at scrape time by
  :class:`api.metrics_collector.StoreCollector`: the same for every API process,
  so aggregate them with ``max``, not ``sum``.

With ``C3DSIM_METRICS_TOKEN`` set, a scrape must send
``Authorization: Bearer <token>``; unset (or empty), ``/metrics`` is open,
for a scraper on the internal network. It shows counts over all tenants,
never one tenant's data, and needs no API key.
"""

from __future__ import annotations

import hmac
import threading
from typing import Annotated, Final

import redis
from fastapi import APIRouter, Depends, FastAPI, Request, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from prometheus_client import (
    GC_COLLECTOR,
    PLATFORM_COLLECTOR,
    PROCESS_COLLECTOR,
    CollectorRegistry,
    Counter,
    Histogram,
)
from prometheus_client.exposition import choose_encoder
from redis.backoff import NoBackoff
from redis.retry import Retry
from starlette.types import Scope

from api.deps import AppServices, ServicesDep
from api.metrics_collector import StoreCollector
from api.problems import Problem

PATH: Final = "/metrics"
UNMATCHED: Final = "unmatched"
# Anything else (a client may send any token as a method) is counted as "other".
_METHODS: Final = frozenset({"GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS"})
# From a cached key lookup (milliseconds) to an upload or a `Prefer: wait=30`.
_LATENCY_BUCKETS_S: Final = (
    0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0,
)  # fmt: skip
# A scrape must answer within Prometheus's timeout also with Redis gone: no
# retries, and a second at most per attempt.
_REDIS_TIMEOUT_S: Final = 1.0
_REALM: Final = 'Bearer realm="c3dsim-metrics"'

_bearer = HTTPBearer(
    scheme_name="metrics_token",
    auto_error=False,
    description="C3DSIM_METRICS_TOKEN, when the deployment sets one.",
)


class HttpMetrics:
    """One app's metrics: its own registry, so that apps built side by side (tests) never clash."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        for collector in (PROCESS_COLLECTOR, PLATFORM_COLLECTOR, GC_COLLECTOR):
            self.registry.register(collector)
        self.requests = Counter(
            "c3dsim_http_requests",
            "HTTP requests answered, by method, route template and status code.",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "c3dsim_http_request_duration_seconds",
            "Time from the request's start until its response was sent.",
            ["method", "route"],
            buckets=_LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self._children: dict[tuple[str, str, int], tuple[Counter, Histogram]] = {}
        self._stores: StoreCollector | None = None
        self._stores_lock = threading.Lock()

    def observe(self, *, method: str, route: str, status: int, duration_s: float) -> None:
        method = method if method in _METHODS else "other"
        key = (method, route, status)
        children = self._children.get(key)
        if children is None:
            # ``labels`` checks and locks each time; a child, once made, is the same
            # object forever. Bounded: methods x route templates x status codes.
            children = (
                self.requests.labels(method, route, str(status)),
                self.latency.labels(method, route),
            )
            self._children[key] = children
        children[0].inc()
        children[1].observe(duration_s)

    def stores(self, services: AppServices) -> StoreCollector:
        """The collector reading Redis and PostgreSQL, registered with this app's registry.

        Made on the first scrape: it needs the engine the lifespan opened.
        """
        with self._stores_lock:
            if self._stores is None:
                assert services.settings.redis_url is not None  # the lifespan checked
                client = redis.Redis.from_url(
                    services.settings.redis_url,
                    socket_connect_timeout=_REDIS_TIMEOUT_S,
                    socket_timeout=_REDIS_TIMEOUT_S,
                    retry=Retry(NoBackoff(), 0),
                )
                self._stores = StoreCollector(engine=services.engine, redis_client=client)
                self.registry.register(self._stores)
            return self._stores


def route_template(scope: Scope) -> str:
    # The router records the route it matched in the scope (a 405 too), and the
    # middlewares share that dict, so it is there once the app returns.
    path = getattr(scope.get("route"), "path", None)
    return path if isinstance(path, str) else UNMATCHED


def _require_token(
    services: ServicesDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    configured = services.settings.metrics_token
    expected = configured.get_secret_value() if configured is not None else ""
    if not expected:
        return
    if credentials is None:
        raise Problem(
            401,
            "missing_metrics_token",
            "send the metrics token as Authorization: Bearer <token>",
            headers={"WWW-Authenticate": _REALM},
        )
    # Constant time: the comparison must not tell how much of a guess was right.
    if not hmac.compare_digest(credentials.credentials.encode(), expected.encode()):
        raise Problem(
            401,
            "invalid_metrics_token",
            "the metrics token is not valid",
            headers={"WWW-Authenticate": f'{_REALM}, error="invalid_token"'},
        )


router = APIRouter(tags=["operations"])


@router.get(
    PATH,
    summary="Prometheus metrics: this process's HTTP traffic, queues and comparisons",
    dependencies=[Depends(_require_token)],
    response_class=Response,
    responses={200: {"content": {"text/plain": {}}}},
)
def metrics(request: Request, services: ServicesDep) -> Response:
    # A plain def: FastAPI runs it in a worker thread, where the collector's
    # blocking reads of Redis and PostgreSQL do not stall the event loop.
    http_metrics: HttpMetrics = request.app.state.http_metrics
    http_metrics.stores(services)
    encode, content_type = choose_encoder(request.headers.get("accept", ""))
    return Response(encode(http_metrics.registry), media_type=content_type)


def install(app: FastAPI) -> HttpMetrics:
    """Mount ``/metrics``; the metrics returned are what ``RequestContextMiddleware`` counts in."""
    http_metrics = HttpMetrics()
    app.state.http_metrics = http_metrics
    app.include_router(router)
    return http_metrics
