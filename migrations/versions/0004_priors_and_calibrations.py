"""Fleet priors and calibrations per tenant; quotes of a vehicle not yet seen.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_table(
        "priors",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("prior_id", sa.String(length=40), nullable=False),
        sa.Column("tenant_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("body", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["tenant_id"],
            ["tenants.id"],
            name=op.f("fk_priors_tenant_id_tenants"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_priors")),
        sa.UniqueConstraint("prior_id", name=op.f("uq_priors_prior_id")),
        sa.UniqueConstraint("tenant_id", "version", name=op.f("uq_priors_tenant_id_version")),
    )
    op.create_index(
        "uq_priors_active_tenant_id",
        "priors",
        ["tenant_id"],
        unique=True,
        sqlite_where=sa.text("active"),
        postgresql_where=sa.text("active"),
    )
    op.create_table(
        "calibrations",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("calibration_id", sa.String(length=40), nullable=False),
        sa.Column("tenant_id", sa.Integer(), nullable=False),
        sa.Column("version", sa.Integer(), nullable=False),
        sa.Column("active", sa.Boolean(), nullable=False),
        sa.Column("prior_pk", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("body", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["prior_pk"],
            ["priors.id"],
            name=op.f("fk_calibrations_prior_pk_priors"),
            ondelete="SET NULL",
        ),
        sa.ForeignKeyConstraint(
            ["tenant_id"],
            ["tenants.id"],
            name=op.f("fk_calibrations_tenant_id_tenants"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_calibrations")),
        sa.UniqueConstraint("calibration_id", name=op.f("uq_calibrations_calibration_id")),
        sa.UniqueConstraint("tenant_id", "version", name=op.f("uq_calibrations_tenant_id_version")),
    )
    op.create_index(
        "uq_calibrations_active_tenant_id",
        "calibrations",
        ["tenant_id"],
        unique=True,
        sqlite_where=sa.text("active"),
        postgresql_where=sa.text("active"),
    )
    with op.batch_alter_table("quotes", schema=None) as batch_op:
        batch_op.alter_column("vehicle_pk", existing_type=sa.Integer(), nullable=True)
        batch_op.alter_column("profile_version", existing_type=sa.Integer(), nullable=True)


def downgrade() -> None:
    # Quotes of vehicles never seen have no vehicle to keep them under.
    op.execute(sa.text("DELETE FROM quotes WHERE vehicle_pk IS NULL"))
    with op.batch_alter_table("quotes", schema=None) as batch_op:
        batch_op.alter_column("profile_version", existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column("vehicle_pk", existing_type=sa.Integer(), nullable=False)
    op.drop_index("uq_calibrations_active_tenant_id", table_name="calibrations")
    op.drop_table("calibrations")
    op.drop_index("uq_priors_active_tenant_id", table_name="priors")
    op.drop_table("priors")
