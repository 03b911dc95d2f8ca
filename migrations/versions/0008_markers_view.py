"""comparison_markers as a view of each result's per_marker, not a second copy (issue 10).

The table held, row by row, what the result's JSON holds already: each run
inserted one row per marker (and deleted the old ones on a rerun), which was
40% of PostgreSQL's CPU per comparison (50 heap and index inserts, 50 foreign
key checks, the JSON walked again). As a view the rows are the result's own
entries, expanded when read: the same columns, nothing to keep in step on a
rerun, a recomputation or an erasure, and no cost to a run. A query by
``result_id`` reads only that result (the predicate reaches the table).

Revision ID: 0008_markers_view
Revises: 0007_result_json_text
Created: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0008_markers_view"
down_revision: str | None = "0007_result_json_text"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

# Schema 1 and 2 entries both carry these keys; one missing reads as NULL.
_EXPANDED = """
SELECT r.id AS result_id, (m.position - 1)::integer AS position, m.label, m.pearson,
       m.mse, m.rmse, m.frames, m.per_axis
FROM comparison_results AS r
CROSS JOIN LATERAL ROWS FROM (
    json_to_recordset(r.result -> 'per_marker') AS (
        label text, pearson double precision, mse double precision,
        rmse double precision, frames integer, per_axis jsonb
    )
) WITH ORDINALITY AS m(label, pearson, mse, rmse, frames, per_axis, position)
"""


def upgrade() -> None:
    op.drop_table("comparison_markers")
    op.execute(f"CREATE VIEW comparison_markers AS {_EXPANDED}")


def downgrade() -> None:
    op.execute("DROP VIEW comparison_markers")
    op.execute(
        """
        CREATE TABLE comparison_markers (
            result_id uuid NOT NULL,
            position integer NOT NULL,
            label text NOT NULL,
            pearson double precision,
            mse double precision,
            rmse double precision,
            frames integer NOT NULL,
            per_axis jsonb NOT NULL,
            CONSTRAINT pk_comparison_markers PRIMARY KEY (result_id, position),
            CONSTRAINT fk_comparison_markers_result_id_comparison_results
                FOREIGN KEY (result_id) REFERENCES comparison_results (id) ON DELETE CASCADE
        )
        """
    )
    op.execute(f"INSERT INTO comparison_markers {_EXPANDED}")
