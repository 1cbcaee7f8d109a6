"""A tenant's model family (docs/model.md, section 14): `paper` (the default, and every tenant's so
far) or `per_state`.

Profiles gain their goodness of fit and family comparison, quotes and calibrations the family
they used; those live in the rows' JSON bodies, so only the tenant's column is new.

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-18
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0005"
down_revision: str | None = "0004"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    # One statement both dialects take, the check with the column: SQLite adds no constraint
    # to an existing table otherwise (but by rebuilding it, which its foreign keys forbid).
    op.execute(
        "ALTER TABLE tenants ADD COLUMN model_family VARCHAR(16) DEFAULT 'paper' NOT NULL "
        "CONSTRAINT ck_tenants_model_family CHECK (model_family IN ('paper', 'per_state'))"
    )


def downgrade() -> None:
    # Batch mode rebuilds the table on SQLite, without the check and the column.
    with op.batch_alter_table("tenants") as batch:
        batch.drop_constraint(op.f("ck_tenants_model_family"), type_="check")
        batch.drop_column("model_family")
