"""Listing columns: what a listing of a tenant's book reads of its quotes and vehicles without their
stored bodies (docs/service.md, The portfolio).

* `quotes.basis` ("trips" or "hours": the exposure the quote states), `quotes.frequency` (its
  expected claims per unit of that exposure), `quotes.pricing_basis` ("posterior_mean" or
  "mle") and `quotes.run_id` (the renewal run that issued it; null for every quote so far), with
  the index (tenant_id, vehicle_pk, id) that finds each vehicle's latest quote;
* `vehicles.latest_h0`, `latest_n_trips`, `latest_n_frames` and `latest_fitted_at`: its latest
  profile's.

The quotes and profiles stored before it are read a thousand rows at a time, in the order of
their primary keys, and their columns filled by the functions the service writes them with
(`services.listing_columns`), so the values are those it would have written; the same Python
on SQLite and PostgreSQL (no JSON functions of either). The downgrade drops the columns.

Revision ID: 0009
Revises: 0008
Create Date: 2026-12-23
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import sqlalchemy as sa
from alembic import op

from app.services.listing_columns import quote_columns, stored_profile_columns

revision: str = "0009"
down_revision: str | None = "0008"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: Rows read and updated per statement.
_CHUNK = 1000

_quotes = sa.table(
    "quotes",
    sa.column("id", sa.Integer),
    sa.column("body", sa.JSON),
    sa.column("basis", sa.String),
    sa.column("frequency", sa.Float),
    sa.column("pricing_basis", sa.String),
)
_vehicles = sa.table(
    "vehicles",
    sa.column("id", sa.Integer),
    sa.column("profile_version", sa.Integer),
    sa.column("latest_h0", sa.Float),
    sa.column("latest_n_trips", sa.BigInteger),
    sa.column("latest_n_frames", sa.BigInteger),
    sa.column("latest_fitted_at", sa.DateTime(timezone=True)),
)
_profiles = sa.table(
    "risk_profiles",
    sa.column("vehicle_pk", sa.Integer),
    sa.column("version", sa.Integer),
    sa.column("fitted_at", sa.DateTime(timezone=True)),
    sa.column("body", sa.JSON),
)


def _chunks(
    connection: sa.Connection, query: sa.Select[Any], key: sa.ColumnElement[int]
) -> Iterator[Sequence[sa.Row[Any]]]:
    """The rows of `query` in the order of `key`, a chunk at a time (by key, so that updating a
    chunk does not disturb the next read)."""
    after = -1
    while True:
        rows = connection.execute(query.where(key > after).order_by(key).limit(_CHUNK)).all()
        if not rows:
            return
        yield rows
        after = rows[-1][0]


def _fill_quotes(connection: sa.Connection) -> None:
    update = (
        _quotes.update()
        .where(_quotes.c.id == sa.bindparam("quote_pk"))
        .values(
            basis=sa.bindparam("new_basis"),
            frequency=sa.bindparam("new_frequency"),
            pricing_basis=sa.bindparam("new_pricing_basis"),
        )
    )
    query = sa.select(_quotes.c.id, _quotes.c.body)
    for chunk in _chunks(connection, query, _quotes.c.id):
        values = []
        for row in chunk:
            columns = quote_columns(row.body)
            values.append(
                {
                    "quote_pk": row.id,
                    "new_basis": columns["basis"],
                    "new_frequency": columns["frequency"],
                    "new_pricing_basis": columns["pricing_basis"],
                }
            )
        connection.execute(update, values)


def _fill_vehicles(connection: sa.Connection) -> None:
    update = (
        _vehicles.update()
        .where(_vehicles.c.id == sa.bindparam("vehicle"))
        .values(
            latest_h0=sa.bindparam("h0"),
            latest_n_trips=sa.bindparam("n_trips"),
            latest_n_frames=sa.bindparam("n_frames"),
            latest_fitted_at=sa.bindparam("fitted_at"),
        )
    )
    query = sa.select(_vehicles.c.id, _profiles.c.fitted_at, _profiles.c.body).join(
        _profiles,
        (_profiles.c.vehicle_pk == _vehicles.c.id)
        & (_profiles.c.version == _vehicles.c.profile_version),
    )
    for chunk in _chunks(connection, query, _vehicles.c.id):
        values = []
        for row in chunk:
            columns = stored_profile_columns(row.body)
            values.append(
                {
                    "vehicle": row.id,
                    "h0": columns["latest_h0"],
                    "n_trips": columns["latest_n_trips"],
                    "n_frames": columns["latest_n_frames"],
                    "fitted_at": row.fitted_at,
                }
            )
        connection.execute(update, values)


def upgrade() -> None:
    with op.batch_alter_table("quotes") as batch:
        batch.add_column(sa.Column("basis", sa.String(length=8), nullable=True))
        batch.add_column(sa.Column("frequency", sa.Float(), nullable=True))
        batch.add_column(sa.Column("pricing_basis", sa.String(length=16), nullable=True))
        batch.add_column(sa.Column("run_id", sa.String(length=40), nullable=True))
    with op.batch_alter_table("vehicles") as batch:
        batch.add_column(sa.Column("latest_h0", sa.Float(), nullable=True))
        batch.add_column(sa.Column("latest_n_trips", sa.BigInteger(), nullable=True))
        batch.add_column(sa.Column("latest_n_frames", sa.BigInteger(), nullable=True))
        batch.add_column(sa.Column("latest_fitted_at", sa.DateTime(timezone=True), nullable=True))
    connection = op.get_bind()
    _fill_quotes(connection)
    _fill_vehicles(connection)
    with op.batch_alter_table("quotes") as batch:
        batch.alter_column("basis", existing_type=sa.String(length=8), nullable=False)
        batch.alter_column("pricing_basis", existing_type=sa.String(length=16), nullable=False)
        batch.create_index(
            "ix_quotes_tenant_id_vehicle_pk_id", ["tenant_id", "vehicle_pk", "id"], unique=False
        )


def downgrade() -> None:
    # Batch mode rebuilds the tables on SQLite, without the columns.
    with op.batch_alter_table("vehicles") as batch:
        batch.drop_column("latest_fitted_at")
        batch.drop_column("latest_n_frames")
        batch.drop_column("latest_n_trips")
        batch.drop_column("latest_h0")
    with op.batch_alter_table("quotes") as batch:
        batch.drop_index("ix_quotes_tenant_id_vehicle_pk_id")
        batch.drop_column("run_id")
        batch.drop_column("pricing_basis")
        batch.drop_column("frequency")
        batch.drop_column("basis")
