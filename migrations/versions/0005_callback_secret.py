"""A per-tenant secret that signs deliveries to comparisons' callback_url.

Revision ID: 0005
Revises: 0004
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | None = None
depends_on: str | None = None


def upgrade() -> None:
    op.add_column("tenants", sa.Column("callback_secret", sa.Text(), nullable=True))


def downgrade() -> None:
    op.drop_column("tenants", "callback_secret")
