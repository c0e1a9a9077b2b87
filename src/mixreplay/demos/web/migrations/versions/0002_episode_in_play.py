"""An episode in play is its row: a revision for conditional updates and the time of its
first key batch (the keys accepted so far go in `keys`, their count in `steps`).

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-17
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("episodes", sa.Column("revision", sa.Integer, nullable=False,
                                        server_default="0"))
    op.add_column("episodes", sa.Column("first_batch_at", sa.Float, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("episodes") as batch:
        batch.drop_column("first_batch_at")
        batch.drop_column("revision")
