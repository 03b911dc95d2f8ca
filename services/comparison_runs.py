"""Running a comparison: the body of the worker's task.

Safe to run twice, and to rerun after a crash at any point. It claims the row
(queued or running -> running) in one committed statement, computes outside
any transaction, then writes the result and the status atomically (one
statement, or one transaction), the result keyed by
``(comparison_id, algorithm_version)`` (its marker rows are a view of it).
A comparison that already succeeded (or failed) is returned untouched.

Speed matters here (a worker runs dozens per second), so the statements are
SQL text sent through the session's psycopg connection, prepared: one round
trip to claim (autocommit), and one to write the result and the status
(autocommit too) unless someone listens for the event; then the result, the
status and the webhook deliveries are one transaction.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager
from dataclasses import dataclass
from importlib import metadata
from typing import Final, TypeAlias

import numpy as np
import psycopg
from sqlalchemy import Connection
from sqlalchemy.exc import DBAPIError, InterfaceError, OperationalError
from sqlalchemy.orm import Session

from services.analysis import pipeline
from services.comparison_lifecycle import ComparisonStatus, transitions
from services.db.models import utcnow
from services.errors import ComparisonNotFound
from services.indicators import NothingToCompare
from services.options import parse_options
from services.recording_cache import RecordingCache
from services.results.curves import curves_key
from services.storage.blobs import BlobStore
from services.webhooks.events import enqueue_comparison_deliveries

logger = logging.getLogger(__name__)

# The analysis' own version (paper-1, c3dsim-2 and c3dsim-3 so far): see the pipeline.
ALGORITHM_VERSION: Final = pipeline.ALGORITHM_VERSION
INTERNAL_ERROR: Final = "internal_error"

# The result, upserted: keyed by comparison and algorithm version, a rerun
# replaces what the earlier run wrote. The JSON goes as text and is kept as
# written (a ``json`` column): never a dict the driver would encode again.
# Its marker rows are a view of it (``comparison_markers``): nothing more to write.
_RESULT_COLUMNS: Final = (
    "result", "pearson", "mse", "rmse", "coverage", "frames_compared", "markers_compared",
    "ezc3d_version", "numpy_version", "duration_ms", "computed_at",
)  # fmt: skip
_ON_CONFLICT: Final = f"""
ON CONFLICT (comparison_id, algorithm_version) DO UPDATE
SET {", ".join(f"{name} = EXCLUDED.{name}" for name in _RESULT_COLUMNS)}
"""
_INSERT_INTO: Final = (
    f"INSERT INTO comparison_results (id, comparison_id, algorithm_version, "
    f"{', '.join(_RESULT_COLUMNS)})"
)
_UPSERT_RESULT: Final = f"""
{_INSERT_INTO}
VALUES (%(result_id)s, %(comparison_id)s, %(algorithm_version)s, %(result)s::json,
    {", ".join(f"%({name})s" for name in _RESULT_COLUMNS[1:])})
{_ON_CONFLICT}
"""
# The same upsert, of the row ``transitions.succeed_unheard`` updated (none if
# it updated none). Typed: a SELECT's parameters get no type from the columns
# they go to (a str or a None would be text), as a VALUES list's do.
_RESULT_TYPES: Final = {
    "result": "json", "pearson": "float8", "mse": "float8", "rmse": "float8",
    "coverage": "float8", "frames_compared": "int4", "markers_compared": "int4",
    "ezc3d_version": "text", "numpy_version": "text", "duration_ms": "float8",
    "computed_at": "timestamptz",
}  # fmt: skip
assert tuple(_RESULT_TYPES) == _RESULT_COLUMNS
_UPSERT_RESULT_OF_FINISHED: Final = f"""
{_INSERT_INTO}
SELECT %(result_id)s::uuid, finished.id, %(algorithm_version)s::text,
    {", ".join(f"%({name})s::{kind}" for name, kind in _RESULT_TYPES.items())}
FROM finished
{_ON_CONFLICT}
"""


# Autocommit connections (the worker's: a session around one statement costs
# more CPU than the statement) or sessions, for the run's one-statement steps.
SingleStatements: TypeAlias = Callable[[], AbstractContextManager[Connection | Session]]


@dataclass(frozen=True, slots=True)
class RunOutcome:
    status: ComparisonStatus  # the comparison's final status: succeeded or failed
    deliveries: int = 0  # webhook deliveries this run enqueued (worth a prompt send)


def run_comparison(
    *,
    session_factory: Callable[[], Session],
    blobs: BlobStore,
    comparison_id: uuid.UUID,
    public_url: str | None = None,
    single_statements: SingleStatements | None = None,
    recordings: RecordingCache | None = None,
    running_stale_after_s: float = 0.0,
) -> RunOutcome:
    """Run the comparison; the outcome holds its final status (``succeeded`` or ``failed``).

    ``single_statements``, if given, makes autocommit connections (or
    sessions): the claim and, nobody listening, the success are one statement
    each, and then cost no BEGIN and COMMIT round trips. ``recordings``,
    if given, keeps the arrays read for the next runs (a worker's, for its life).
    ``running_stale_after_s``: a comparison already running is run again only
    once it has been running this long (a worker passes its task time limit).

    ``NothingToCompare`` ends as ``failed`` with its code and message. Any
    other exception ends as ``failed`` with code ``internal_error``, is logged
    with its traceback and raised again. Raises ``ComparisonNotFound`` for an
    unknown id.
    """
    with _one_statement(session_factory, single_statements) as on:
        claim = transitions.claim(on, comparison_id, running_stale_after_s=running_stale_after_s)
        if claim is None:
            status = transitions.status_of(on, comparison_id)
            if status is None:
                raise ComparisonNotFound(comparison_id)
            return RunOutcome(status)
    try:
        started = time.perf_counter()
        # Parsed at upload; a comparison never runs the C3D reader.
        load = (recordings or RecordingCache(budget_bytes=0)).load
        reference = load(blobs, claim.reference_arrays_key)
        candidate = load(blobs, claim.candidate_arrays_key)
        analysed = pipeline.analyse_with_curves(reference, candidate, parse_options(claim.options))
        duration_ms = (time.perf_counter() - started) * 1000.0
        _store_curves(blobs, comparison_id, analysed)
        deliveries = _write_result(
            session_factory,
            single_statements,
            comparison_id,
            analysed,
            duration_ms,
            public_url,
        )
    except NothingToCompare as exc:
        return RunOutcome(
            ComparisonStatus.FAILED,
            _record_failure(session_factory, comparison_id, exc.code, exc.message, public_url),
        )
    except Exception as exc:
        if _database_unavailable(exc):
            # Not this comparison's fault: it stays `running`, and the sweeper
            # queues it again once the run is overdue.
            logger.warning(
                "database unavailable while running; left for the sweeper",
                extra={"comparison_id": str(comparison_id)},
            )
            raise
        logger.exception(
            "comparison failed with an internal error",
            extra={"comparison_id": str(comparison_id)},
        )
        try:
            _record_failure(
                session_factory,
                comparison_id,
                INTERNAL_ERROR,
                "An internal error stopped this comparison; it has been logged.",
                public_url,
            )
        except Exception:
            logger.exception(
                "could not record the failure", extra={"comparison_id": str(comparison_id)}
            )
        raise
    return RunOutcome(ComparisonStatus.SUCCEEDED, deliveries)


@contextlib.contextmanager
def _one_statement(
    session_factory: Callable[[], Session], single_statements: SingleStatements | None
) -> Iterator[transitions.SessionOrConnection]:
    """Where a step of one statement runs: ``single_statements``' (autocommit), else a
    transaction of ``session_factory``'s."""
    if single_statements is None:
        with session_factory() as session, session.begin():
            yield session
        return
    with single_statements() as on:
        if isinstance(on, Session):
            # With autocommit, begin() and its commit send nothing: psycopg has
            # no transaction open.
            with on.begin():
                yield on
        else:
            yield on


def _database_unavailable(exc: Exception) -> bool:
    # psycopg's own too: the run's statements go to the driver, and on an
    # autocommit connection nothing of SQLAlchemy's wraps what they raise.
    if isinstance(
        exc, OperationalError | InterfaceError | psycopg.OperationalError | psycopg.InterfaceError
    ):
        return True
    return isinstance(exc, DBAPIError) and exc.connection_invalidated


def _store_curves(blobs: BlobStore, comparison_id: uuid.UUID, analysed: pipeline.Analysis) -> None:
    # Before the result's transaction: a result never points at curves not
    # yet stored; a crash in between leaves a blob the rerun overwrites.
    curves = analysed.curves
    if curves is not None and not curves.empty:
        key = curves_key(comparison_id, ALGORITHM_VERSION)
        blobs.put_bytes(key, curves.to_bytes())


def _write_result(
    session_factory: Callable[[], Session],
    single_statements: SingleStatements | None,
    comparison_id: uuid.UUID,
    analysed: pipeline.Analysis,
    duration_ms: float,
    public_url: str | None,
) -> int:
    """The result and the status ``succeeded``, together; the deliveries it enqueued.

    Nobody listening (most runs): one statement, autocommit with
    ``single_statements``. Else (or the comparison deleted meanwhile) one
    transaction: the result, the status and the deliveries of the event.
    """
    # Neither reads the result's model: the frame-by-frame result is written from its
    # document, never validated here (``services.results.document``).
    pooled = analysed.headline()
    row = {
        "result_id": uuid.uuid4(),
        "comparison_id": comparison_id,
        "algorithm_version": ALGORITHM_VERSION,
        "result": analysed.to_json().decode(),
        **pooled._asdict(),
        "ezc3d_version": _ezc3d_version(),
        "numpy_version": np.__version__,
        "duration_ms": duration_ms,
        "computed_at": utcnow(),
    }
    with _one_statement(session_factory, single_statements) as on:
        if transitions.succeed_unheard(
            on,
            comparison_id,
            algorithm_version=ALGORITHM_VERSION,
            pooled=pooled,
            then=(_UPSERT_RESULT_OF_FINISHED, row),
        ):
            return 0
    # Someone listens (or the row is gone): the status and its deliveries in one
    # transaction, so that the event cannot be lost. The guarded statement wrote nothing.
    with session_factory() as session, session.begin():
        finished = transitions.succeed(
            session,
            comparison_id,
            algorithm_version=ALGORITHM_VERSION,
            pooled=pooled,
            along_with=(_UPSERT_RESULT, row),
        )
        if not finished.listened:
            return 0
        return enqueue_comparison_deliveries(
            session=session, comparison_id=comparison_id, public_url=public_url
        )


def _record_failure(
    session_factory: Callable[[], Session],
    comparison_id: uuid.UUID,
    code: str,
    message: str,
    public_url: str | None = None,
) -> int:
    """Mark the comparison failed; returns the webhook deliveries enqueued with it."""
    with session_factory() as session, session.begin():
        finished = transitions.fail(session, comparison_id, code=code, message=message)
        if finished is None or not finished.listened:
            return 0
        return enqueue_comparison_deliveries(
            session=session, comparison_id=comparison_id, public_url=public_url
        )


@functools.cache
def _ezc3d_version() -> str:
    return metadata.version("ezc3d")
