"""Tenants take turns at the batch workers: each keeps when a worker last claimed one of its
jobs, and a worker claims for the tenant that has waited longest since. A batch job has a
kind: an upload's trip log, or a fleet prior fitted as its request asks (no upload).

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-22
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0008"
down_revision: str | None = "0007"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.add_column(
        "tenants", sa.Column("batch_claimed_at", sa.DateTime(timezone=True), nullable=True)
    )
    with op.batch_alter_table("batch_jobs") as batch:
        batch.add_column(
            sa.Column("kind", sa.String(16), server_default="trip_log", nullable=False)
        )
        batch.add_column(sa.Column("request", sa.JSON(), nullable=True))


def downgrade() -> None:
    # Batch mode rebuilds the tables on SQLite, without the columns.
    with op.batch_alter_table("batch_jobs") as batch:
        batch.drop_column("request")
        batch.drop_column("kind")
    with op.batch_alter_table("tenants") as batch:
        batch.drop_column("batch_claimed_at")
