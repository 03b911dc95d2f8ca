"""A comparison run's own database steps and options parsing: the worker's CPU per call.

    python benchmarks/bench_run_steps.py [--calls 3000] [--rounds 7]

Starts an embedded PostgreSQL (as the tests do) and times, in alternating
rounds, the calling thread's CPU (``thread_time``) of one prepared statement
sent to the driver (``SELECT 1``: the statement itself is not what is
measured) inside each way the run can hold a connection:

* ``held``: a psycopg connection held open, the floor;
* ``connection``: an autocommit SQLAlchemy ``Connection``, as the worker's claim
  and success are sent now (``make_autocommit_connections``);
* ``autocommit session``: an autocommit ``Session`` with ``begin()``, as they
  were sent before (and batch items still are);
* ``transaction``: a ``Session`` in a transaction (BEGIN and COMMIT round trips
  too), as the success was sent before;

and ``parse_options`` of stored default options, decoded afresh per call (as
each claim's are), which is parsed once per distinct options now.

Medians over the rounds; in process on its own, without the service's
contention (PERF.md's in-situ numbers are ~1.7x these). Not part of the test
suite: it asserts nothing, it prints.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import orjson

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from devstack.servers import start_postgres
from services.db.session import make_autocommit_connections, make_engine, make_session_factory
from services.options import _parse_options, parse_options, validate_options

_SQL = "SELECT 1"


def _cpu_us(step: Callable[[], object], calls: int) -> float:
    began = time.thread_time()
    for _ in range(calls):
        step()
    return (time.thread_time() - began) / calls * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()

    postgres = start_postgres(Path(tempfile.mkdtemp(prefix="bench-run-steps-")))
    try:
        engine = make_engine(postgres.url, pool_size=1, max_overflow=1)
        connections = make_autocommit_connections(engine)
        autocommit_sessions = make_session_factory(engine, autocommit=True)
        transactions = make_session_factory(engine)
        held = make_engine(postgres.url).raw_connection()
        held_driver = held.driver_connection
        assert held_driver is not None
        held_driver.autocommit = True

        def on_held() -> None:
            held_driver.execute(_SQL, prepare=True).fetchone()

        def on_connection() -> None:
            with connections() as connection:
                connection.connection.driver_connection.execute(_SQL, prepare=True).fetchone()  # type: ignore[union-attr]

        def on_autocommit_session() -> None:
            with autocommit_sessions() as session, session.begin():
                driver = session.connection().connection.driver_connection
                driver.execute(_SQL, prepare=True).fetchone()  # type: ignore[union-attr]

        def in_transaction() -> None:
            with transactions() as session, session.begin():
                driver = session.connection().connection.driver_connection
                driver.execute(_SQL, prepare=True).fetchone()  # type: ignore[union-attr]

        stored = orjson.dumps(validate_options({}))
        fresh = [orjson.loads(stored) for _ in range(args.calls)]
        each = iter(())

        def parse_each_time() -> None:
            _parse_options(next(each))

        def parse_once() -> None:
            parse_options(next(each))

        steps: dict[str, Callable[[], object]] = {
            "statement on a held connection": on_held,
            "in an autocommit Connection (now)": on_connection,
            "in an autocommit Session (before)": on_autocommit_session,
            "in a transaction (the success before)": in_transaction,
            "parse_options, every call (before)": parse_each_time,
            "parse_options, once per distinct options (now)": parse_once,
        }
        samples: dict[str, list[float]] = {name: [] for name in steps}
        for _ in range(args.rounds):
            for name, step in steps.items():
                each = iter(fresh)
                samples[name].append(_cpu_us(step, args.calls))
        print(f"{args.calls} calls x {args.rounds} rounds, CPU of the calling thread per call")
        for name, values in samples.items():
            print(f"{statistics.median(values):9.1f} us  {name}")
        held.close()
        engine.dispose()
    finally:
        postgres.stop()


if __name__ == "__main__":
    main()
