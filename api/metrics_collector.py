"""What the shared stores say about the service, read when Prometheus scrapes.

The API and the workers are separate processes, possibly on separate hosts,
so nothing here counts events in memory: each scrape reads the truth from
where every process writes it.

* Redis: the length of each Celery queue (kombu's Redis transport keeps one
  list per queue and priority) and the messages delivered but not yet
  acknowledged (running or prefetched tasks, all queues together).
* PostgreSQL: comparisons by status, failed comparisons by ``error_code``,
  and the stored run durations (``comparison_results.duration_ms``) as a
  cumulative histogram.

Each of the three reads (``redis``, ``postgres_comparisons``,
``postgres_durations``) is bounded (socket timeouts for Redis, a statement
timeout for PostgreSQL). One that fails leaves its series out and says so in
``c3dsim_metrics_source_up{source=...}``; the other reads' series and the
caller's own metrics are still exposed.

Both PostgreSQL reads are whole-table aggregates, measured at about 0.15 s
(comparisons) and 0.3-0.5 s (results) per million rows on two cores. Far
beyond that, the histogram's read times out first and only its series go;
the cure then is counters kept in the result's transaction, not a longer
timeout.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Final, cast

import redis
from prometheus_client.core import (
    CounterMetricFamily,
    GaugeMetricFamily,
    HistogramMetricFamily,
    Metric,
)
from prometheus_client.registry import Collector
from sqlalchemy import Connection, Engine, Table, func, select

from broker.drain import PENDING_KEY
from broker.queue import QUEUES
from broker.transport import Channel

# Every module that defines a failure of its own, so that _codes finds its class
# (subclasses exist only once imported): the rowing layer's.
from services.analysis import rowing as _rowing  # noqa: F401
from services.comparison_runs import INTERNAL_ERROR
from services.db.models import COMPARISON_STATUSES, ComparisonResultRow, ComparisonRow
from services.erasure import RECORDING_DELETED
from services.indicators import NothingToCompare
from services.sweeper import TOO_MANY_ATTEMPTS

log = logging.getLogger(__name__)

# Upper bounds (seconds) of the run-duration buckets. A comparison of stored
# arrays takes milliseconds; the top buckets reach the task's time limit.
DURATION_BUCKETS_S: Final[tuple[float, ...]] = (
    0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0,
)  # fmt: skip
# Per statement: two run per scrape, and with Redis's second they must stay
# well inside Prometheus's scrape timeout (10 s by default).
STATEMENT_TIMEOUT_MS: Final = 2000
# error_code is set on every failure the code records; NULL would be a row
# failed by hand.
UNKNOWN_REASON: Final = "unknown"


def _codes(error: type[NothingToCompare]) -> set[str]:
    return {error.code}.union(*(_codes(sub) for sub in error.__subclasses__()))


# Exposed at 0 before the first such failure: an alert on increase() sees
# the first one too (a series that appears at 1 shows no increase).
# Reasons found in the rows but not listed here are exposed as they appear.
KNOWN_FAILURE_REASONS: Final = frozenset(
    {*_codes(NothingToCompare), INTERNAL_ERROR, TOO_MANY_ATTEMPTS, RECORDING_DELETED}
)

# The reads a scrape makes: the values of c3dsim_metrics_source_up's label.
SOURCES: Final = ("redis", "postgres_comparisons", "postgres_durations")

_COMPARISONS = cast(Table, ComparisonRow.__table__)
_RESULTS = cast(Table, ComparisonResultRow.__table__)


def queue_keys(queue: str) -> list[str]:
    """The Redis lists holding ``queue``'s messages, as kombu's Redis transport names them.

    Priority 0 is the queue's own name; each other priority step ``p`` is
    ``queue + "\\x06\\x16" + p`` (kombu's separator), e.g. ``"interactive\\x06\\x163"``.
    Messages without a priority all land in the first list.
    """
    return [
        queue if step == 0 else f"{queue}{Channel.sep}{step}" for step in Channel.priority_steps
    ]


@dataclass(frozen=True, slots=True)
class QueueDepths:
    waiting: dict[str, int]  # per queue: messages no worker has taken yet
    unacked: int  # taken by a worker, not yet acknowledged (acks_late: running or prefetched)
    # Interactive comparisons waiting for a drain (broker.drain): under load most
    # of the interactive work waits there, not as messages.
    pending_interactive: int = 0


def read_queue_depths(client: redis.Redis, queues: Sequence[str] = QUEUES) -> QueueDepths:
    """Every queue's length in one round trip; a queue without a list has length 0.

    Raises what redis-py raises when Redis cannot be reached.
    """
    with client.pipeline(transaction=False) as pipe:
        for queue in queues:
            for key in queue_keys(queue):
                pipe.llen(key)
        pipe.hlen(Channel.unacked_key)
        pipe.llen(PENDING_KEY)
        answers = pipe.execute()
    per_queue = len(Channel.priority_steps)
    waiting = {
        queue: sum(int(n) for n in answers[i * per_queue : (i + 1) * per_queue])
        for i, queue in enumerate(queues)
    }
    return QueueDepths(
        waiting=waiting, unacked=int(answers[-2]), pending_interactive=int(answers[-1])
    )


@dataclass(frozen=True, slots=True)
class ComparisonCounts:
    by_status: dict[str, int]  # every status, 0 included
    failures_by_reason: dict[str, int]  # failed comparisons by error_code


@dataclass(frozen=True, slots=True)
class DurationHistogram:
    buckets_s: tuple[float, ...]  # upper bounds, ascending
    cumulative: tuple[int, ...]  # results with duration <= each bound
    count: int
    sum_s: float


@contextmanager
def bounded_connection(engine: Engine, statement_timeout_ms: int) -> Iterator[Connection]:
    """A connection in a transaction whose statements stop after ``statement_timeout_ms``."""
    with engine.connect() as connection, connection.begin():
        # Local to the transaction: the pooled connection goes back to
        # requests without the timeout.
        connection.execute(
            select(func.set_config("statement_timeout", str(statement_timeout_ms), True))
        )
        yield connection


def read_comparison_counts(
    engine: Engine, *, statement_timeout_ms: int = STATEMENT_TIMEOUT_MS
) -> ComparisonCounts:
    """Comparisons of all tenants by status, and the failed ones by error code.

    One statement, grouped by ``(status, error_code)``: a pass over
    ``comparisons`` (parallel, about 0.15 s per million rows). Raises
    SQLAlchemy's errors, the statement timeout's included.
    """
    grouped = select(_COMPARISONS.c.status, _COMPARISONS.c.error_code, func.count()).group_by(
        _COMPARISONS.c.status, _COMPARISONS.c.error_code
    )
    with bounded_connection(engine, statement_timeout_ms) as connection:
        rows = connection.execute(grouped).all()
    by_status = dict.fromkeys(COMPARISON_STATUSES, 0)
    failures = dict.fromkeys(KNOWN_FAILURE_REASONS, 0)
    for status, code, n in rows:
        by_status[status] = by_status.get(status, 0) + n
        if status == "failed":
            reason = code or UNKNOWN_REASON
            failures[reason] = failures.get(reason, 0) + n
    return ComparisonCounts(by_status=by_status, failures_by_reason=failures)


def read_duration_histogram(
    engine: Engine,
    *,
    buckets_s: Sequence[float] = DURATION_BUCKETS_S,
    statement_timeout_ms: int = STATEMENT_TIMEOUT_MS,
) -> DurationHistogram:
    """``comparison_results.duration_ms`` as cumulative bucket counts, in seconds.

    One pass over ``comparison_results`` with a ``FILTER`` per bucket: the
    buckets are ``<=`` bounds like Prometheus's ``le``, which the half-open
    ranges of ``width_bucket`` are not. About 0.3-0.5 s per million results;
    an index on ``duration_ms`` would make it an index-only scan (about half
    that). Raises SQLAlchemy's errors, the statement timeout's included.
    """
    bounds = tuple(sorted(buckets_s))
    duration_ms = _RESULTS.c.duration_ms
    histogram = select(
        *(func.count().filter(duration_ms <= bound * 1000.0) for bound in bounds),
        func.count(),
        func.coalesce(func.sum(duration_ms), 0.0),
    )
    with bounded_connection(engine, statement_timeout_ms) as connection:
        counts = connection.execute(histogram).one()
    return DurationHistogram(
        buckets_s=bounds,
        cumulative=tuple(int(n) for n in counts[: len(bounds)]),
        count=int(counts[len(bounds)]),
        sum_s=float(counts[len(bounds) + 1]) / 1000.0,
    )


def queue_families(depths: QueueDepths) -> list[Metric]:
    waiting = GaugeMetricFamily(
        "c3dsim_queue_depth",
        "Messages waiting in a Celery queue (all priorities), as Redis holds them.",
        labels=["queue"],
    )
    for queue, n in depths.waiting.items():
        waiting.add_metric([queue], n)
    unacked = GaugeMetricFamily(
        "c3dsim_queue_unacked",
        "Messages taken by a worker and not yet acknowledged (running or prefetched tasks).",
        value=depths.unacked,
    )
    pending = GaugeMetricFamily(
        "c3dsim_interactive_pending",
        "Interactive comparisons waiting for a drain task to run them (not counted as messages).",
        value=depths.pending_interactive,
    )
    return [waiting, unacked, pending]


def comparison_families(counts: ComparisonCounts) -> list[Metric]:
    statuses = GaugeMetricFamily(
        "c3dsim_comparisons",
        "Comparisons by status, all tenants.",
        labels=["status"],
    )
    for status, n in counts.by_status.items():
        statuses.add_metric([status], n)
    # A counter although read from the rows: a failed comparison stays failed,
    # so the count only grows (deleting rows would read as a counter reset).
    failures = CounterMetricFamily(
        "c3dsim_comparison_failures",
        "Failed comparisons by error code, all tenants.",
        labels=["reason"],
    )
    for reason, n in sorted(counts.failures_by_reason.items()):
        failures.add_metric([reason], n)
    return [statuses, failures]


def duration_family(h: DurationHistogram) -> Metric:
    durations = HistogramMetricFamily(
        "c3dsim_comparison_duration_seconds",
        "Time a worker spent loading both recordings' arrays and comparing them, "
        "one observation per stored result.",
        unit="seconds",
    )
    durations.add_metric(
        [],
        [(repr(float(b)), n) for b, n in zip(h.buckets_s, h.cumulative, strict=True)]
        + [("+Inf", h.count)],
        sum_value=h.sum_s,
    )
    return durations


class StoreCollector(Collector):
    """A Prometheus collector that reads Redis and PostgreSQL on every scrape.

    ``collect`` blocks for up to the stores' timeouts: call it from a thread,
    not an event loop.
    """

    def __init__(
        self,
        *,
        engine: Engine,
        redis_client: redis.Redis,
        queues: Sequence[str] = QUEUES,
        statement_timeout_ms: int = STATEMENT_TIMEOUT_MS,
    ) -> None:
        self.engine = engine
        self.redis_client = redis_client
        self.queues = tuple(queues)
        self.statement_timeout_ms = statement_timeout_ms

    def describe(self) -> Iterable[Metric]:
        # Nothing up front: registering must not read the stores.
        return []

    def collect(self) -> Iterator[Metric]:
        up = GaugeMetricFamily(
            "c3dsim_metrics_source_up",
            "1 if the store answered this scrape (its series are present), else 0.",
            labels=["source"],
        )
        took = GaugeMetricFamily(
            "c3dsim_metrics_source_duration_seconds",
            "How long reading the store took during this scrape.",
            labels=["source"],
        )
        families: list[Metric] = []
        # Read apart, so that one slow or failed read costs only its own series.
        reads: dict[str, Callable[[], list[Metric]]] = {
            "redis": self._queues,
            "postgres_comparisons": self._comparisons,
            "postgres_durations": self._durations,
        }
        for source, read in reads.items():
            began = time.perf_counter()
            try:
                families += read()
            except Exception as exc:
                log.warning(
                    "metrics: %s did not answer: %s",
                    source,
                    type(exc).__name__,
                    extra={"source": source},
                )
                up.add_metric([source], 0)
            else:
                up.add_metric([source], 1)
            took.add_metric([source], time.perf_counter() - began)
        yield from families
        yield up
        yield took

    def _queues(self) -> list[Metric]:
        return queue_families(read_queue_depths(self.redis_client, self.queues))

    def _comparisons(self) -> list[Metric]:
        counts = read_comparison_counts(self.engine, statement_timeout_ms=self.statement_timeout_ms)
        return comparison_families(counts)

    def _durations(self) -> list[Metric]:
        histogram = read_duration_histogram(
            self.engine, statement_timeout_ms=self.statement_timeout_ms
        )
        return [duration_family(histogram)]


__all__ = [
    "DURATION_BUCKETS_S",
    "KNOWN_FAILURE_REASONS",
    "SOURCES",
    "ComparisonCounts",
    "DurationHistogram",
    "QueueDepths",
    "StoreCollector",
    "bounded_connection",
    "comparison_families",
    "duration_family",
    "queue_families",
    "queue_keys",
    "read_comparison_counts",
    "read_duration_histogram",
    "read_queue_depths",
]
