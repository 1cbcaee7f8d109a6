"""The apply step of a batch job: each vehicle's new trips recorded, counted and refitted.

A vehicle's trips are read back from the job's `TripStore` and applied in transactions of up to
APPLY_GROUP_TRIPS (fewer if the job's memory budget holds fewer), each with one refit, under
the same unique (vehicle, trip_id) rule as single posts: an upload repeated, or a job run
again after a crash, counts no trip twice.
"""

from __future__ import annotations

import hashlib
import itertools
import operator
from collections.abc import Iterator

import numpy as np
from sqlalchemy.orm import Session, sessionmaker

from app.db import repositories
from app.db.base import utc_now
from app.services import trip_history
from app.services.count_records import pack_counts
from app.services.job_queue import JobRun
from app.services.state_spaces import space_from_json
from app.services.trip_store import TripStore
from app.services.trip_summaries import trip_summary_json
from app.services.vehicle_counts import add_counts, lock_vehicle
from models import StateSpace, TransitionCounts, TripCounter, TripSummary

#: A vehicle's new trips are applied in transactions of at most this many (one refit each),
#: or of as many as the job's memory budget holds, if fewer.
APPLY_GROUP_TRIPS = 1000

Entry = tuple[str, str, bytes]
"""A suspended trip in the store: vehicle_id, trip_id, record."""


def apply_trips(
    sessions: sessionmaker[Session],
    tenant_id: int,
    space: StateSpace,
    store: TripStore,
    content_sha256: str,
    run: JobRun,
    group_trips: int,
) -> Iterator[None]:
    """Apply each vehicle's new trips, in transactions of up to `group_trips` trips with one
    refit each, yielding after each: there the job may be saved and given back. Trips are
    finished (resumed from the store) a group at a time, so memory holds one group's
    summaries (and the next group's records).

    It goes on after `run.applied_through`, the last trip applied by an earlier attempt that
    gave the job back (`job_resume`), if set, and keeps it up to date; at each yield a vehicle
    counts in `vehicles_done` once all of its trips are applied."""
    counter = TripCounter(space)
    rest = store.suspended(after=run.applied_through)
    for vehicle_id, entries in itertools.groupby(rest, key=operator.itemgetter(0)):
        for group, last in _groups(entries, group_trips):
            summaries = counter.finish_many(counter.resume([record for _, _, record in group]))
            trips = [
                (trip_id, summary)
                for (_, trip_id, _), summary in zip(group, summaries, strict=True)
            ]
            _apply_group(sessions, tenant_id, space, vehicle_id, trips, content_sha256, run)
            run.applied_through = (vehicle_id, group[-1][1])
            if last:
                run.progress["vehicles_done"] += 1
            yield


def _groups(entries: Iterator[Entry], size: int) -> Iterator[tuple[list[Entry], bool]]:
    """The entries in lists of up to `size`, each with whether it is the last."""
    group = list(itertools.islice(entries, size))
    while group:
        following = list(itertools.islice(entries, size))
        yield group, not following
        group = following


def _apply_group(
    sessions: sessionmaker[Session],
    tenant_id: int,
    space: StateSpace,
    vehicle_id: str,
    trips: list[tuple[str, TripSummary]],
    content_sha256: str,
    run: JobRun,
) -> None:
    """Record a vehicle's trips that are new, add their counts and refit: one transaction."""
    with sessions.begin() as session:
        vehicle = lock_vehicle(session, tenant_id, vehicle_id, space)
        stored_space = space_from_json(vehicle.state_space)
        recorded = repositories.recorded_trip_ids(
            session, vehicle.id, [trip_id for trip_id, _ in trips]
        )
        new_trips = []
        for trip_id, summary in trips:
            if trip_id in recorded:
                run.progress["trips_duplicate"] += 1
                continue
            if stored_space != summary.counts.space:
                run.error(
                    vehicle_id=vehicle_id,
                    trip_id=trip_id,
                    reason="the vehicle's counts are under another state space",
                )
                continue
            new_trips.append((trip_id, summary))
            run.progress["trips_applied"] += 1
        if not new_trips:
            return
        matrices = np.array([summary.counts.matrix for _, summary in new_trips])
        now = utc_now()
        repositories.insert_trips(
            session,
            [
                {
                    "vehicle_pk": vehicle.id,
                    "trip_id": trip_id,
                    "content_sha256": hashlib.sha256(
                        f"batch:{content_sha256}:{vehicle_id}:{trip_id}".encode()
                    ).hexdigest(),
                    "summary": trip_summary_json(trip_id, summary, None),
                    "counts": record,
                    "created_at": now,
                }
                for (trip_id, summary), record in zip(new_trips, pack_counts(matrices), strict=True)
            ],
        )
        trip_history.record_trips(session, vehicle.id, stored_space, matrices)
        add_counts(session, vehicle, TransitionCounts.total([t.counts for _, t in new_trips]))
