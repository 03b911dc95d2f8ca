"""comparison_results.result stored uncompressed (STORAGE EXTERNAL): CPU over disk (issue 10).

A result (about 0.8 KB per marker, 41 KB for 50) is past TOAST's 2 KB
threshold, so PostgreSQL compressed every one with pglz (the only method this
build has; lz4 is not compiled into the embedded server): a third of
PostgreSQL's CPU per comparison, spent again on each poll's decompression,
to halve bytes that are small already. Stored out of line as they are, they
take twice the disk (about 4 GB instead of 2 per 100,000 50-marker results)
and cost nothing to write or read. Rows already compressed stay so until rewritten.

Revision ID: 0009_result_uncompressed
Revises: 0008_markers_view
Created: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0009_result_uncompressed"
down_revision: str | None = "0008_markers_view"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.execute("ALTER TABLE comparison_results ALTER COLUMN result SET STORAGE EXTERNAL")


def downgrade() -> None:
    op.execute("ALTER TABLE comparison_results ALTER COLUMN result SET STORAGE EXTENDED")
