"""Operators and their episodes.

Revision ID: 0001
Revises:
Create Date: 2026-05-20
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "operators",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("token_sha256", sa.String(64), nullable=False, unique=True),
        sa.Column("sequence_seed", sa.BigInteger, nullable=False),
        sa.Column("next_layout_index", sa.Integer, nullable=False, server_default="0"),
        sa.Column("consent", sa.Text, nullable=False),
        sa.Column("created_at", sa.Float, nullable=False),
    )
    op.create_table(
        "episodes",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("operator_id", sa.Integer, sa.ForeignKey("operators.id"), nullable=False),
        sa.Column("layout_index", sa.Integer, nullable=False),
        sa.Column("layout_seed", sa.BigInteger, nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("params_digest", sa.String(64), nullable=False),
        sa.Column("fps", sa.Float, nullable=False),
        sa.Column("started_at", sa.Float, nullable=False),
        sa.Column("finished_at", sa.Float, nullable=True),
        sa.Column("steps", sa.Integer, nullable=True),
        sa.Column("success", sa.Boolean, nullable=True),
        sa.Column("keys", sa.Text, nullable=True),
        sa.Column("obs", sa.LargeBinary, nullable=True),
        sa.Column("actions", sa.LargeBinary, nullable=True),
        sa.Column("rewards", sa.LargeBinary, nullable=True),
        sa.Column("terminations", sa.LargeBinary, nullable=True),
        sa.Column("truncations", sa.LargeBinary, nullable=True),
    )
    op.create_index("ix_episodes_operator_id", "episodes", ["operator_id"])
    op.create_index("ix_episodes_status", "episodes", ["status"])


def downgrade() -> None:
    op.drop_index("ix_episodes_status", "episodes")
    op.drop_index("ix_episodes_operator_id", "episodes")
    op.drop_table("episodes")
    op.drop_table("operators")
