"""The migrations build the models' schema from nothing, and take it all down again."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator

import psycopg
import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import Engine, inspect, make_url, text

from devstack.servers import PostgresHandle
from services.db.base import Base
from services.db.migrate import downgrade, upgrade
from services.db.models import DEFAULT_TENANT_ID
from services.db.session import make_engine
from tests.conftest import REPO

CORE_TABLES = {"tenants", "recordings", "comparisons", "comparison_results"}
VIEWS = {"comparison_markers"}
# Every table of every feature's models (services.db.models imports them all).
TABLES = set(Base.metadata.tables)


@pytest.fixture
def empty_database(postgres: PostgresHandle) -> Iterator[str]:
    """The URL of a new, empty database on the test server, dropped afterwards."""
    name = "c3dsim_migrations"
    with psycopg.connect(postgres.url, autocommit=True) as admin:
        admin.execute(f"DROP DATABASE IF EXISTS {name}")
        admin.execute(f"CREATE DATABASE {name}")
    try:
        yield make_url(postgres.url).set(database=name).render_as_string(hide_password=False)
    finally:
        with psycopg.connect(postgres.url, autocommit=True) as admin:
            admin.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")


def _tables(engine: Engine) -> set[str]:
    return set(inspect(engine).get_table_names()) - {"alembic_version"}


def _views(engine: Engine) -> set[str]:
    return set(inspect(engine).get_view_names())


def test_upgrade_builds_every_table_and_the_default_tenant(empty_database: str) -> None:
    assert CORE_TABLES | {"api_keys"} <= TABLES
    upgrade(empty_database)
    engine = make_engine(empty_database)
    try:
        assert _tables(engine) == TABLES
        assert _views(engine) == VIEWS
        with engine.connect() as connection:
            tenants = connection.execute(text("SELECT id, name FROM tenants")).all()
        assert tenants == [(DEFAULT_TENANT_ID, "default")]
    finally:
        engine.dispose()


def test_the_migrated_schema_is_the_models_schema(empty_database: str) -> None:
    upgrade(empty_database)
    engine = make_engine(empty_database)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(
                connection, opts={"compare_type": True, "compare_server_default": True}
            )
            assert compare_metadata(context, Base.metadata) == []
    finally:
        engine.dispose()


def test_downgrade_to_base_leaves_no_table_and_upgrade_works_again(empty_database: str) -> None:
    upgrade(empty_database)
    downgrade(empty_database, "base")
    engine = make_engine(empty_database)
    try:
        assert _tables(engine) == set() and _views(engine) == set()
        upgrade(empty_database)
        assert _tables(engine) == TABLES
    finally:
        engine.dispose()


def test_the_alembic_command_line_takes_the_url_from_x(empty_database: str) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "alembic", "-x", f"url={empty_database}", "upgrade", "head"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    engine = make_engine(empty_database)
    try:
        assert _tables(engine) == TABLES
    finally:
        engine.dispose()


# Two markers as a schema-2 result holds them (per_axis: [x, y, z] per indicator).
_PER_MARKER = [
    {"label": "LASI", "frames": 600, "pearson": 0.25, "mse": 4.5, "rmse": 2.121320343559642,
     "per_axis": {"pearson": [0.5, None, 1.0]}},
    {"label": "RASI", "frames": 598, "pearson": None, "mse": 0.0, "rmse": 0.0,
     "per_axis": {"pearson": [None, None, None]}},
]  # fmt: skip


def _insert_result(engine: Engine, result: dict[str, object]) -> None:
    with engine.begin() as connection:
        # The result alone: its comparison and recordings do not matter here.
        connection.execute(text("SET LOCAL session_replication_role = replica"))
        connection.execute(
            text(
                "INSERT INTO comparison_results (id, comparison_id, algorithm_version, "
                "result, coverage, frames_compared, markers_compared, ezc3d_version, "
                "numpy_version, duration_ms) VALUES (gen_random_uuid(), gen_random_uuid(), "
                "'c3dsim-3', CAST(:result AS json), 1, 600, 2, 'e', 'n', 1)"
            ),
            {"result": json.dumps(result)},
        )


def _marker_rows(engine: Engine) -> list[tuple[object, ...]]:
    with engine.connect() as connection:
        return [
            tuple(row)
            for row in connection.execute(
                text(
                    "SELECT position, label, pearson, mse, rmse, frames, per_axis "
                    "FROM comparison_markers ORDER BY result_id, position"
                )
            )
        ]


def test_comparison_markers_expand_each_result_and_a_downgrade_keeps_them_as_rows(
    empty_database: str,
) -> None:
    upgrade(empty_database)
    engine = make_engine(empty_database)
    try:
        _insert_result(engine, {"schema_version": 2, "per_marker": _PER_MARKER})
        expected = [
            (i, m["label"], m["pearson"], m["mse"], m["rmse"], m["frames"], m["per_axis"])
            for i, m in enumerate(_PER_MARKER)
        ]
        assert _marker_rows(engine) == expected
        downgrade(empty_database, "0007_result_json_text")
        assert "comparison_markers" in _tables(engine) and _views(engine) == set()
        assert _marker_rows(engine) == expected
        upgrade(empty_database)
        assert _views(engine) == VIEWS and _marker_rows(engine) == expected
    finally:
        engine.dispose()


def test_a_result_is_stored_uncompressed(empty_database: str) -> None:
    upgrade(empty_database)
    engine = make_engine(empty_database)
    try:
        # 50 markers' worth, past TOAST's threshold and very compressible.
        _insert_result(engine, {"schema_version": 2, "per_marker": _PER_MARKER * 25})
        with engine.connect() as connection:
            method, stored, length = connection.execute(
                text(
                    "SELECT pg_column_compression(result), pg_column_size(result), "
                    "octet_length(result::text) FROM comparison_results"
                )
            ).one()
        assert method is None and stored >= length > 2000
    finally:
        engine.dispose()
