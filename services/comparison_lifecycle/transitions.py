"""Every change of a comparison's status, each one guarded statement.

A transition is an ``UPDATE ... WHERE status IN (...)``: the guard is what
makes it safe when two workers, a worker and the sweeper, or a late duplicate
message race for the same row; whoever's statement does not match changed
nothing, and says so (``None``, ``False``, or an id left out of a list).
They run in the caller's transaction and never commit: the boundary (the
task, the sweep, the request) does.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, Final, TypeAlias, cast

from sqlalchemy import Connection, Select, Table, func, literal, select, update
from sqlalchemy.orm import Session

from services.comparison_lifecycle.status import CLAIMABLE, FINAL, ComparisonStatus
from services.db.models import ComparisonRow, utcnow
from services.results.model import Headline

TOO_MANY_ATTEMPTS: Final = "too_many_attempts"

_COMPARISONS = cast(Table, ComparisonRow.__table__)
_C = _COMPARISONS.c

# What a reset clears: the run's own traces. The pooled columns and the
# current result stay until a new result replaces them.
_RESET: Final[dict[str, Any]] = {
    "status": ComparisonStatus.QUEUED,
    "attempts": 0,
    "error_code": None,
    "error_message": None,
    "started_at": None,
    "finished_at": None,
    "requeued_at": None,
}


@dataclass(frozen=True, slots=True)
class Claim:
    """What a claimed comparison's run needs: where its arrays are, and its options."""

    reference_arrays_key: str
    candidate_arrays_key: str
    options: dict[str, Any]


# The pooled numbers a success copies onto the comparison (to list and sort by): the
# result's headline (``services.results.model.Headline``). Their names: columns of
# comparisons and comparison_results, and the keys of ``indicators`` in the API's
# summaries of both.
POOLED_COLUMNS: Final = Headline._fields


@dataclass(frozen=True, slots=True)
class Finished:
    """A comparison just given its final status."""

    # A callback_url or an active endpoint subscribed to the event: deliveries
    # to enqueue. Known from the UPDATE itself, so most runs (nobody
    # listening) spend no query on webhooks.
    listened: bool


def queued_row(
    *,
    tenant_id: uuid.UUID,
    reference_id: uuid.UUID,
    candidate_id: uuid.UUID,
    options: dict[str, Any],
    callback_url: str | None,
    created_at: datetime | None = None,
) -> dict[str, Any]:
    """A new comparison's columns, queued (the one start of every comparison's life):
    for a request's INSERT or a batch's many."""
    return {
        "id": uuid.uuid4(),
        "tenant_id": tenant_id,
        "reference_id": reference_id,
        "candidate_id": candidate_id,
        "options": options,
        "options_schema_version": options["schema_version"],
        "status": ComparisonStatus.QUEUED,
        "attempts": 0,
        "callback_url": callback_url,
        "created_at": utcnow() if created_at is None else created_at,
    }


# What the run's statements are given: a session (in its transaction, if it has
# one), or a connection (an autocommit one: a session around one statement
# costs the worker twice the CPU of the connection alone).
SessionOrConnection: TypeAlias = Session | Connection


def _driver(on: SessionOrConnection) -> Any:
    """The psycopg connection under ``on``, in its transaction (if it has one).

    The run's statements go to it as SQL text, prepared by psycopg on repeat:
    SQLAlchemy's statement machinery (cache keys, compiled-statement lookup,
    result wrapping) cost more worker CPU than PostgreSQL spent on them.
    """
    connection = on.connection() if isinstance(on, Session) else on
    return connection.connection.driver_connection


_CLAIMABLE_SQL: Final = ", ".join(f"'{status}'" for status in CLAIMABLE)
_CLAIM: Final = f"""
UPDATE comparisons AS c
SET status = '{ComparisonStatus.RUNNING}', started_at = %(now)s, attempts = c.attempts + 1
FROM recordings AS reference, recordings AS candidate
WHERE c.id = %(comparison_id)s AND c.status IN ({_CLAIMABLE_SQL})
    -- A running row is taken over only once its run cannot still be alive
    -- (it has outlived the task time limit): a duplicate message for a live
    -- run (the sweeper's re-publish beside a slow claim) must not run it twice.
    AND (c.status <> '{ComparisonStatus.RUNNING}' OR c.started_at IS NULL
         OR c.started_at <= %(stale_before)s)
    AND reference.id = c.reference_id AND candidate.id = c.candidate_id
RETURNING reference.arrays_key, candidate.arrays_key, c.options
"""


def claim(
    session: SessionOrConnection, comparison_id: uuid.UUID, *, running_stale_after_s: float = 0.0
) -> Claim | None:
    """queued, or running for longer than ``running_stale_after_s`` (its worker died) ->
    running, one more attempt; None if not claimable (or unknown).

    One statement (the recordings joined in the UPDATE): the claim and what
    the run reads are a single round trip.
    """
    now = utcnow()
    stale_before = now - timedelta(seconds=running_stale_after_s)
    params = {"comparison_id": comparison_id, "now": now, "stale_before": stale_before}
    row = _driver(session).execute(_CLAIM, params, prepare=True).fetchone()
    return None if row is None else Claim(row[0], row[1], row[2])


def status_of(session: SessionOrConnection, comparison_id: uuid.UUID) -> ComparisonStatus | None:
    found = session.scalar(select(_C.status).where(_C.id == comparison_id))
    return None if found is None else ComparisonStatus(found)


# Whether anyone listens for the event (a callback_url, or an active endpoint
# subscribed to it), known from the UPDATE itself: see ``Finished``.
_LISTENED_SQL: Final = """
c.callback_url IS NOT NULL OR EXISTS (
    SELECT 1 FROM webhook_endpoints AS e
    WHERE e.tenant_id = c.tenant_id AND e.disabled_at IS NULL
        AND e.event_types @> ARRAY[%(event)s]::text[]
)
"""
_SUCCEEDED_SET: Final = f"""
UPDATE comparisons AS c
SET status = '{ComparisonStatus.SUCCEEDED}', finished_at = %(now)s,
    algorithm_version = %(algorithm_version)s, error_code = NULL, error_message = NULL,
    pearson = %(pearson)s, mse = %(mse)s, rmse = %(rmse)s, coverage = %(coverage)s,
    frames_compared = %(frames_compared)s, markers_compared = %(markers_compared)s
WHERE c.id = %(comparison_id)s
"""
_SUCCEED: Final = f"{_SUCCEEDED_SET} RETURNING {_LISTENED_SQL}"
# The same UPDATE, guarded by "nobody listens": see ``succeed_unheard``.
_SUCCEED_UNHEARD: Final = f"{_SUCCEEDED_SET} AND NOT ({_LISTENED_SQL}) RETURNING c.id"


def succeed(
    session: Session,
    comparison_id: uuid.UUID,
    *,
    algorithm_version: str,
    pooled: Headline,
    along_with: tuple[str, dict[str, Any]] | None = None,
) -> Finished:
    """-> succeeded, with the pooled numbers of the result just written beside it.

    Unguarded on purpose: the result is upserted in this transaction, and the
    newest result is the current one whatever a concurrent run recorded.

    ``along_with``: a data-modifying statement (SQL and its parameters, named
    apart from this one's) run in the same statement, as a ``WITH``: the run
    writes its result and this status in one round trip.
    """
    params = _succeeded_params(comparison_id, algorithm_version, pooled)
    sql = _SUCCEED
    if along_with is not None:
        before, its_params = along_with
        sql = f"WITH along_with AS ({before}) {_SUCCEED}"
        params |= its_params
    row = _driver(session).execute(sql, params, prepare=True).fetchone()
    # No row: the comparison was deleted meanwhile (its results with it).
    return Finished(listened=bool(row is not None and row[0]))


def _succeeded_params(
    comparison_id: uuid.UUID, algorithm_version: str, pooled: Headline
) -> dict[str, Any]:
    return {
        "comparison_id": comparison_id,
        "now": utcnow(),
        "algorithm_version": algorithm_version,
        **pooled._asdict(),
        "event": f"comparison.{ComparisonStatus.SUCCEEDED}",
    }


def succeed_unheard(
    session: SessionOrConnection,
    comparison_id: uuid.UUID,
    *,
    algorithm_version: str,
    pooled: Headline,
    then: tuple[str, dict[str, Any]],
) -> bool:
    """-> succeeded if nobody listens for the event; whether it did.

    The common case of ``succeed`` in one statement, which an autocommit
    session sends as one round trip: no transaction around it, because
    without a listener there are no deliveries to enqueue beside it. False
    (nothing written) when a callback_url or an active endpoint subscribed to
    ``comparison.succeeded`` exists, or the comparison was deleted: then call
    ``succeed`` in a transaction and enqueue the deliveries in it.

    No weaker than ``succeed``: the listener condition is the same, read in
    the same statement as the UPDATE, on its snapshot; a subscription
    committed before that snapshot stops this statement, and the transaction
    that follows reads it again on a later one. (Under READ COMMITTED a
    concurrent update of the row makes PostgreSQL recheck the guard on the
    row's newest version, the subscriptions still on the statement's snapshot.)

    ``then``: a data-modifying statement (SQL and its parameters, named apart
    from this one's, or equal to them) run in the same statement, as a
    ``WITH``, reading the updated row's id as ``finished.id``: the run writes
    its result only together with this status (``SELECT ... FROM finished``).
    """
    params = _succeeded_params(comparison_id, algorithm_version, pooled)
    after, its_params = then
    sql = (
        f"WITH finished AS ({_SUCCEED_UNHEARD}), then_write AS ({after}) "
        "SELECT count(*) FROM finished"
    )
    row = _driver(session).execute(sql, params | its_params, prepare=True).fetchone()
    return bool(row is not None and row[0])


_FAIL: Final = f"""
UPDATE comparisons AS c
SET status = '{ComparisonStatus.FAILED}', finished_at = %(now)s,
    error_code = %(code)s, error_message = %(message)s
-- A concurrent delivery of the same task may have recorded a success.
WHERE c.id = %(comparison_id)s AND c.status <> '{ComparisonStatus.SUCCEEDED}'
RETURNING {_LISTENED_SQL}
"""


def fail(session: Session, comparison_id: uuid.UUID, *, code: str, message: str) -> Finished | None:
    """-> failed with ``code``; None if it had succeeded (a success is never undone)."""
    params = {
        "comparison_id": comparison_id,
        "now": utcnow(),
        "code": code,
        "message": message,
        "event": f"comparison.{ComparisonStatus.FAILED}",
    }
    row = _driver(session).execute(_FAIL, params, prepare=True).fetchone()
    return None if row is None else Finished(listened=bool(row[0]))


def fail_queued(
    session: Session, *, of_recordings: Sequence[uuid.UUID], code: str, message: str
) -> None:
    """Queued comparisons of these recordings -> failed: they could never be claimed now."""
    session.execute(
        update(_COMPARISONS)
        .where(
            _C.status == ComparisonStatus.QUEUED,
            _C.reference_id.in_(of_recordings) | _C.candidate_id.in_(of_recordings),
        )
        .values(
            status=ComparisonStatus.FAILED,
            error_code=code,
            error_message=message,
            finished_at=utcnow(),
        )
    )


def _dead_running(
    *, started_before: datetime, max_attempts: int, hopeless: bool, limit: int
) -> Select[tuple[uuid.UUID]]:
    tries = _C.attempts >= max_attempts if hopeless else _C.attempts < max_attempts
    return (
        select(_C.id)
        .where(_C.status == ComparisonStatus.RUNNING, _C.started_at < started_before, tries)
        .limit(limit)
        .with_for_update(skip_locked=True)
    )


def end_hopeless(
    session: Session, *, started_before: datetime, max_attempts: int, now: datetime, limit: int
) -> list[uuid.UUID]:
    """Running since before ``started_before`` after ``max_attempts`` starts -> failed, for good.

    ``FOR UPDATE SKIP LOCKED``: two sweepers never take the same row.
    """
    message = func.concat(
        literal("started "),
        _C.attempts,
        literal(
            " times, and each time its worker died or was stopped at the task time limit "
            "before it finished; it is not retried again"
        ),
    )
    dead = _dead_running(
        started_before=started_before, max_attempts=max_attempts, hopeless=True, limit=limit
    )
    statement = (
        update(_COMPARISONS)
        .where(_C.id.in_(dead.scalar_subquery()))
        .values(
            status=ComparisonStatus.FAILED,
            finished_at=now,
            error_code=TOO_MANY_ATTEMPTS,
            error_message=message,
        )
        .returning(_C.id)
    )
    return list(session.scalars(statement))


def requeue_dead(
    session: Session, *, started_before: datetime, max_attempts: int, now: datetime, limit: int
) -> list[uuid.UUID]:
    """Running since before ``started_before`` with attempts left -> queued; publish them."""
    dead = _dead_running(
        started_before=started_before, max_attempts=max_attempts, hopeless=False, limit=limit
    )
    statement = (
        update(_COMPARISONS)
        .where(_C.id.in_(dead.scalar_subquery()))
        .values(status=ComparisonStatus.QUEUED, requeued_at=now)
        .returning(_C.id)
    )
    return list(session.scalars(statement))


def reset(
    session: Session, *, which: Sequence[uuid.UUID] | Select[tuple[uuid.UUID]]
) -> list[uuid.UUID]:
    """Finished comparisons among ``which`` -> queued, attempts from zero; the ids reset.

    ``which`` is ids or a query of ids (lock it ``FOR UPDATE SKIP LOCKED`` so
    that a concurrent batch cannot take the same ones). Comparisons still
    queued or running are left alone: they will run anyway.
    """
    chosen = which.scalar_subquery() if isinstance(which, Select) else list(which)
    statement = (
        update(_COMPARISONS)
        .where(_C.id.in_(chosen), _C.status.in_(FINAL))
        .values(**_RESET)
        .returning(_C.id)
    )
    return list(session.scalars(statement))
