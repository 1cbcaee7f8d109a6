"""Per-trip storage, once: each trip's counts as a compact record, and each vehicle's trip history
in bounded space (docs/model.md, sections 10 and 13).

* `trips.counts`: the trip's (D+3) x (D+3) counts as a `count_records.pack_counts` record; the
  stored summary drops its dense `transition_counts` (the API shows them from the record,
  unchanged).
* `trip_sums`: per vehicle with trips, their number, transitions out of rows 1..D, summed
  counts and each part's between-trip moments.
* `drift_checkpoints`: the cumulative counts the fit route's drift test cuts at.

Existing trips are converted a vehicle at a time, in the order of their primary keys (the order
they were recorded), with the service's own functions (`models.TripHistory`, `count_records`,
`services.trip_history`), so the rows are those the service would have written; a later change
of the record's format (its first byte names it) comes with a migration of its own. The
downgrade writes the dense counts back into each summary and drops the rest.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-22
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
import sqlalchemy as sa
from alembic import op

from app.services.count_records import pack_counts, unpack_counts
from app.services.state_spaces import space_from_json
from app.services.trip_history import stored_checkpoints, stored_sums
from models import Checkpoint, StateSpace, TripHistory, older_half_threshold

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: Trips read and rewritten per statement.
_CHUNK = 1000

_vehicles = sa.table("vehicles", sa.column("id", sa.Integer), sa.column("state_space", sa.JSON))
_trips = sa.table(
    "trips",
    sa.column("id", sa.Integer),
    sa.column("vehicle_pk", sa.Integer),
    sa.column("summary", sa.JSON),
    sa.column("counts", sa.LargeBinary),
)
_trip_sums = sa.table(
    "trip_sums",
    sa.column("vehicle_pk", sa.Integer),
    sa.column("n_trips", sa.BigInteger),
    sa.column("transitions", sa.BigInteger),
    sa.column("counts", sa.LargeBinary),
    sa.column("moments", sa.JSON),
)
_checkpoints = sa.table(
    "drift_checkpoints",
    sa.column("vehicle_pk", sa.Integer),
    sa.column("n_trips", sa.BigInteger),
    sa.column("transitions", sa.BigInteger),
    sa.column("counts", sa.LargeBinary),
)


def _vehicles_with_trips(connection: sa.Connection) -> list[tuple[int, StateSpace]]:
    with_trips = sa.select(_trips.c.id).where(_trips.c.vehicle_pk == _vehicles.c.id).exists()
    rows = connection.execute(
        sa.select(_vehicles.c.id, _vehicles.c.state_space)
        .where(with_trips)
        .order_by(_vehicles.c.id)
    )
    return [(pk, space_from_json(space)) for pk, space in rows]


def _trip_chunks(
    connection: sa.Connection, vehicle_pk: int
) -> Iterator[Sequence[sa.Row[Any, Any, Any]]]:
    """The vehicle's trips (id, summary, counts) in the order they were recorded, a chunk at a
    time (by id, so that rewriting a chunk does not disturb the next read)."""
    after = -1
    while True:
        rows = connection.execute(
            sa.select(_trips.c.id, _trips.c.summary, _trips.c.counts)
            .where(_trips.c.vehicle_pk == vehicle_pk, _trips.c.id > after)
            .order_by(_trips.c.id)
            .limit(_CHUNK)
        ).all()
        if not rows:
            return
        yield rows
        after = rows[-1].id


def _convert_vehicle(connection: sa.Connection, vehicle_pk: int, space: StateSpace) -> None:
    history = TripHistory.empty(space.n_states)
    kept: dict[int, Checkpoint] = {}
    for chunk in _trip_chunks(connection, vehicle_pk):
        summaries = [row.summary for row in chunk]
        matrices = np.array([summary.pop("transition_counts") for summary in summaries])
        records = pack_counts(matrices)
        connection.execute(
            _trips.update()
            .where(_trips.c.id == sa.bindparam("trip_pk"))
            .values(summary=sa.bindparam("new_summary"), counts=sa.bindparam("record")),
            [
                {"trip_pk": row.id, "new_summary": summary, "record": record}
                for row, summary, record in zip(chunk, summaries, records, strict=True)
            ],
        )
        history, new = history.advance(matrices, space.conflict_state)
        threshold = older_half_threshold(history.transitions)
        kept = {n: cp for n, cp in kept.items() if cp.transitions >= threshold}
        kept.update((checkpoint.n_trips, checkpoint) for checkpoint in new)
    sums = stored_sums(history)
    connection.execute(_trip_sums.insert(), {"vehicle_pk": vehicle_pk, **asdict(sums)})
    rows = stored_checkpoints(sorted(kept.values(), key=lambda checkpoint: checkpoint.n_trips))
    if rows:
        connection.execute(
            _checkpoints.insert(), [{"vehicle_pk": vehicle_pk, **asdict(row)} for row in rows]
        )


def upgrade() -> None:
    with op.batch_alter_table("trips") as batch:
        batch.add_column(sa.Column("counts", sa.LargeBinary(), nullable=True))
    op.create_table(
        "trip_sums",
        sa.Column("vehicle_pk", sa.Integer(), nullable=False),
        sa.Column("n_trips", sa.BigInteger(), nullable=False),
        sa.Column("transitions", sa.BigInteger(), nullable=False),
        sa.Column("counts", sa.LargeBinary(), nullable=False),
        sa.Column("moments", sa.JSON(), nullable=False),
        sa.ForeignKeyConstraint(
            ["vehicle_pk"],
            ["vehicles.id"],
            name=op.f("fk_trip_sums_vehicle_pk_vehicles"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("vehicle_pk", name=op.f("pk_trip_sums")),
    )
    op.create_table(
        "drift_checkpoints",
        sa.Column("vehicle_pk", sa.Integer(), nullable=False),
        sa.Column("n_trips", sa.BigInteger(), nullable=False),
        sa.Column("transitions", sa.BigInteger(), nullable=False),
        sa.Column("counts", sa.LargeBinary(), nullable=False),
        sa.ForeignKeyConstraint(
            ["vehicle_pk"],
            ["vehicles.id"],
            name=op.f("fk_drift_checkpoints_vehicle_pk_vehicles"),
            ondelete="CASCADE",
        ),
        sa.PrimaryKeyConstraint("vehicle_pk", "n_trips", name=op.f("pk_drift_checkpoints")),
    )
    connection = op.get_bind()
    for vehicle_pk, space in _vehicles_with_trips(connection):
        _convert_vehicle(connection, vehicle_pk, space)
    with op.batch_alter_table("trips") as batch:
        batch.alter_column("counts", existing_type=sa.LargeBinary(), nullable=False)


def downgrade() -> None:
    connection = op.get_bind()
    for vehicle_pk, space in _vehicles_with_trips(connection):
        for chunk in _trip_chunks(connection, vehicle_pk):
            connection.execute(
                _trips.update()
                .where(_trips.c.id == sa.bindparam("trip_pk"))
                .values(summary=sa.bindparam("old_summary")),
                [
                    {
                        "trip_pk": row.id,
                        "old_summary": {
                            **row.summary,
                            "transition_counts": unpack_counts(row.counts, space.n_states).tolist(),
                        },
                    }
                    for row in chunk
                ],
            )
    op.drop_table("drift_checkpoints")
    op.drop_table("trip_sums")
    with op.batch_alter_table("trips") as batch:
        batch.drop_column("counts")
