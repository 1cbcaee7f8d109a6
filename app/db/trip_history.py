"""A vehicle's trip sums and drift checkpoints (`trip_sums`, `drift_checkpoints`;
`services.trip_history` says what they hold). Written only by transactions that hold the
vehicle's lock; never commits.

The fit route reads the sums (with their moments) and the checkpoint its drift cuts at in one
statement: under PostgreSQL's READ COMMITTED two statements could see two commits, and a batch
committing between them can drop the checkpoint the first one's totals call for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, cast

from sqlalchemy import Executable, Table, and_, bindparam, delete, func, select
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from app.db.tables import DriftCheckpoint, TripSums

# The statements are built once (building one costs more than running it on SQLite) and run
# on the session's connection, without the ORM's per-statement work.
_CHECKPOINTS = cast(Table, DriftCheckpoint.__table__)
_SUMS_TABLE = cast(Table, TripSums.__table__)
_SUMS = select(TripSums.n_trips, TripSums.transitions, TripSums.counts, TripSums.moments).where(
    TripSums.vehicle_pk == bindparam("vehicle_pk")
)
_DROP = delete(_CHECKPOINTS).where(
    _CHECKPOINTS.c.vehicle_pk == bindparam("vehicle_pk"),
    _CHECKPOINTS.c.transitions < bindparam("threshold"),
)


def _by_dialect(
    build: Callable[[Callable[[Table], Any]], Executable],
) -> dict[str, Executable]:
    return {"postgresql": build(pg_insert), "sqlite": build(sqlite_insert)}


def _upsert_sums(insert: Callable[[Table], Any]) -> Executable:
    statement = insert(_SUMS_TABLE)
    changed = ("n_trips", "transitions", "counts", "moments")
    return statement.on_conflict_do_update(  # type: ignore[no-any-return]
        index_elements=["vehicle_pk"], set_={name: statement.excluded[name] for name in changed}
    )


_SAVE_SUMS = _by_dialect(_upsert_sums)
# A checkpoint stored already (the trip before a group may be) stays as it is: its counts are
# the same.
_ADD_CHECKPOINTS = _by_dialect(
    lambda insert: insert(_CHECKPOINTS).on_conflict_do_nothing(
        index_elements=["vehicle_pk", "n_trips"]
    )
)

# The first checkpoint at or past the half point: its running sum reaches
# ceil(S / 2) (`models.older_half_threshold`, in SQL's integer division).
_OLDER = (
    select(func.min(DriftCheckpoint.n_trips))
    .where(
        DriftCheckpoint.vehicle_pk == TripSums.vehicle_pk,
        DriftCheckpoint.transitions >= (TripSums.transitions + 1) // 2,
    )
    .correlate(TripSums)
    .scalar_subquery()
)
_SUMS_AND_OLDER = (
    select(
        TripSums.n_trips,
        TripSums.transitions,
        TripSums.counts,
        TripSums.moments,
        DriftCheckpoint.n_trips,
        DriftCheckpoint.transitions,
        DriftCheckpoint.counts,
    )
    .select_from(TripSums)
    .outerjoin(
        DriftCheckpoint,
        and_(DriftCheckpoint.vehicle_pk == TripSums.vehicle_pk, DriftCheckpoint.n_trips == _OLDER),
    )
    .where(TripSums.vehicle_pk == bindparam("vehicle_pk"))
)


@dataclass(frozen=True, slots=True)
class StoredSums:
    """A `trip_sums` row's values."""

    n_trips: int
    transitions: int
    counts: bytes
    moments: dict[str, Any]


@dataclass(frozen=True, slots=True)
class StoredCheckpoint:
    """A `drift_checkpoints` row's values."""

    n_trips: int
    transitions: int
    counts: bytes


@dataclass(frozen=True, slots=True)
class SumsAndOlder:
    """A vehicle's trip totals and moments and the checkpoint its drift test cuts at (None
    when no checkpoint reaches half: no trip has a transition out of rows 1..D)."""

    n_trips: int
    transitions: int
    counts: bytes
    moments: dict[str, Any]
    older: StoredCheckpoint | None


def get_sums(session: Session, vehicle_pk: int) -> StoredSums | None:
    """The vehicle's sums (None: it has no trips), read for the transaction that holds its
    lock to update."""
    row = session.connection().execute(_SUMS, {"vehicle_pk": vehicle_pk}).first()
    return None if row is None else StoredSums(*row)


def save_sums(session: Session, vehicle_pk: int, sums: StoredSums) -> None:
    """Write the vehicle's sums, inserting its row with its first trips."""
    connection = session.connection()
    connection.execute(
        _SAVE_SUMS[connection.dialect.name], {"vehicle_pk": vehicle_pk, **asdict(sums)}
    )


def add_checkpoints(session: Session, vehicle_pk: int, rows: list[StoredCheckpoint]) -> None:
    """Store checkpoints."""
    if rows:
        connection = session.connection()
        connection.execute(
            _ADD_CHECKPOINTS[connection.dialect.name],
            [{"vehicle_pk": vehicle_pk, **asdict(row)} for row in rows],
        )


def drop_checkpoints_below(session: Session, vehicle_pk: int, transitions: int) -> None:
    """Delete the vehicle's checkpoints whose running sum is below `transitions`."""
    session.connection().execute(_DROP, {"vehicle_pk": vehicle_pk, "threshold": transitions})


def sums_and_older(session: Session, vehicle_pk: int) -> SumsAndOlder | None:
    """The vehicle's sums and its older half's checkpoint, in one statement (None: it has no
    trips)."""
    row = session.connection().execute(_SUMS_AND_OLDER, {"vehicle_pk": vehicle_pk}).first()
    if row is None:
        return None
    n_trips, transitions, counts, moments, older_trips, older_transitions, older_counts = row
    older = (
        None
        if older_trips is None
        else StoredCheckpoint(older_trips, older_transitions, older_counts)
    )
    return SumsAndOlder(n_trips, transitions, counts, moments, older)
