"""comparison_results.result as json, not jsonb: stored and served byte for byte (issue 10).

jsonb re-renders a document on output (", " and ": " separators, keys
reordered): 8% more bytes than the compact JSON the worker writes, and text
that is not the result's own. ``json`` keeps the text as written, still
checked as JSON on the way in, so a poll can send ``result::text`` as it is.

Revision ID: 0007_result_json_text
Revises: 0006
Created: 2026-12-17
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0007_result_json_text"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.execute("ALTER TABLE comparison_results ALTER COLUMN result TYPE json USING result::json")


def downgrade() -> None:
    op.execute("ALTER TABLE comparison_results ALTER COLUMN result TYPE jsonb USING result::jsonb")
