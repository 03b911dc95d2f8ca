"""API keys per tenant (hashes only); comparisons outlive the recordings they compared.

Revision ID: 0002
Revises: 0001
Created: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op
from sqlalchemy.dialects import postgresql

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_UUID = postgresql.UUID(as_uuid=True)
_TIME = sa.DateTime(timezone=True)
_SIDES = ("reference_id", "candidate_id")


def _recording_keys(ondelete: str | None) -> None:
    for column in _SIDES:
        name = f"fk_comparisons_{column}_recordings"
        op.drop_constraint(name, "comparisons", type_="foreignkey")
        op.create_foreign_key(
            name, "comparisons", "recordings", [column], ["id"], ondelete=ondelete
        )


def upgrade() -> None:
    op.create_table(
        "api_keys",
        sa.Column("id", _UUID, nullable=False),
        sa.Column("tenant_id", _UUID, nullable=False),
        sa.Column("name", sa.Text(), nullable=True),
        sa.Column("prefix", sa.Text(), nullable=False),
        sa.Column("key_hash", sa.Text(), nullable=False),
        sa.Column("created_at", _TIME, server_default=sa.func.now(), nullable=False),
        sa.Column("revoked_at", _TIME, nullable=True),
        sa.Column("last_used_at", _TIME, nullable=True),
        sa.PrimaryKeyConstraint("id", name="pk_api_keys"),
        sa.ForeignKeyConstraint(
            ["tenant_id"], ["tenants.id"], name="fk_api_keys_tenant_id_tenants", ondelete="CASCADE"
        ),
        sa.UniqueConstraint("key_hash", name="uq_api_keys_key_hash"),
    )
    op.create_index("ix_api_keys_tenant_id", "api_keys", ["tenant_id"])
    op.create_index("ix_api_keys_prefix", "api_keys", ["prefix"])

    # A deleted recording leaves its comparisons with NULL on that side.
    for column in _SIDES:
        op.alter_column("comparisons", column, nullable=True)
    _recording_keys("SET NULL")


def downgrade() -> None:
    _recording_keys(None)
    # Comparisons of deleted recordings cannot be represented without NULLs.
    op.execute("DELETE FROM comparisons WHERE reference_id IS NULL OR candidate_id IS NULL")
    for column in _SIDES:
        op.alter_column("comparisons", column, nullable=False)
    op.drop_table("api_keys")
