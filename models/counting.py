"""Counting whole trips: `count_trip` and `count_trips` (docs/model.md, sections 1
and 3).

For trips whose frames are all at hand. Both are one pass of `TripCounter` over trips that lie
back to back, so they follow its rules (`models.trip_counter`): what they give for a trip is
what the counter gives for the same frames in any chunks and interleaving.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from models.counts import DEFAULT_DENSITY_BIN_VEH_PER_KM, scalar_density
from models.errors import InvalidParameterError
from models.states import StateSpace
from models.telemetry import Telemetry
from models.trip_counter import TripCounter, TripSummary


def count_trip(
    telemetry: Telemetry,
    space: StateSpace,
    *,
    density_veh_per_km: float | ArrayLike | None = None,
    density_bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM,
) -> TripSummary:
    """Count one trip's transitions in a single compiled pass (docs/model.md, sections 1 and 3).

    `density_veh_per_km` is the trip's traffic density, or one value per frame (NaN where
    unknown), or None. Raises `InvalidTelemetryError` naming the field and frame of the first
    bad value; nothing is counted then.
    """
    starts = np.array([0, telemetry.n_frames], dtype=np.int64)
    return count_trips(
        telemetry,
        starts,
        space,
        density_veh_per_km=density_veh_per_km,
        density_bin_veh_per_km=density_bin_veh_per_km,
    )[0]


def count_trips(
    telemetry: Telemetry,
    trip_starts: ArrayLike,
    space: StateSpace,
    *,
    density_veh_per_km: float | ArrayLike | None = None,
    density_bin_veh_per_km: float = DEFAULT_DENSITY_BIN_VEH_PER_KM,
) -> list[TripSummary]:
    """Count the trips whose frames lie back to back in `telemetry`.

    `trip_starts` is the first frame of each trip followed by the number of frames. Densities:
    one for all trips, one per frame (NaN where unknown), or None. Frame indices in errors are
    positions in `telemetry`.
    """
    starts = np.ascontiguousarray(trip_starts, dtype=np.int64)
    n = telemetry.n_frames
    if starts.ndim != 1 or starts.size < 2 or starts[0] != 0 or starts[-1] != n:
        raise InvalidParameterError("trip_starts", starts.tolist()[:4], f"must run from 0 to {n}")
    sizes = np.diff(starts)
    if np.any(sizes <= 0):
        raise InvalidParameterError("trip_starts", "non-increasing", "every trip needs a frame")
    scalar = scalar_density(density_veh_per_km)
    counter = TripCounter(space, capacity=sizes.size, density_bin_veh_per_km=density_bin_veh_per_km)
    trips = [counter.open() for _ in range(sizes.size)]
    counter.add(
        telemetry,
        np.repeat(np.asarray(trips, dtype=np.int64), sizes),
        density_veh_per_km=None if scalar is not None else density_veh_per_km,
    )
    return [counter.finish(trip, density_veh_per_km=scalar) for trip in trips]
