"""`riskpricing simulate-fleet`: a synthetic fleet to try the service on, from `models.simulate`.

Each vehicle drives the paper's chain with its own parameters, drawn as a fleet prior would
have them: gamma = alpha + beta from Beta(6, 14), theta = alpha / gamma from Beta(4, 6) (so
alpha is about 0.12 and beta 0.18 on average), p0 = 0.9 and p3 = 0.02 for all. Three files
are written, all from one seed (the same seed gives the same bytes):

- `trips.csv.gz` (or `trips.parquet`): the trip log `riskpricing upload` and `POST
  /v1/batches` take, with the columns `vehicle_id, trip_id, t_s, ttc_s, density_veh_per_km`.
  A frame's TTC is the midpoint of its state's interval (empty in free driving, 0.1 s in the
  crash state), so the service counts exactly the simulated transitions; each trip has one
  density, drawn from 10 to 40 veh/km (p0 does not depend on it here).
- `claims-2025.csv`: a year of claims experience per vehicle for `POST /v1/calibrations`. The
  claims are Poisson(kappa exposure_trips h0) at the vehicle's true h0 (the exit probability
  of its chain, not an estimate) with kappa = 0.4 claims per surrogate accident; amounts are
  Gamma with mean 4,500 and CV 0.75. A calibration on these claims should find kappa near
  0.4 and the severity near those figures.
- `vehicles.csv`: each vehicle's true alpha, beta, p0, p3 and h0, to compare the service's
  estimates with.

Only this command imports it (pyarrow is loaded here, never by the service's start-up).
"""

from __future__ import annotations

import csv
import gzip
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from models import RiskChain, StateSpace, TransitionCounts, exit_analysis, simulate_trips

CLAIMS_PER_CRASH = 0.4
"""kappa: claims per surrogate accident of the chain."""
SEVERITY_MEAN = 4500.0
SEVERITY_CV = 0.75
P0 = 0.9
P3 = 0.02
CLAIMS_YEAR = 2025
FIRST_VEHICLE_NUMBER = 1000
"""Vehicles are VIN-1000, VIN-1001, ...: the README's own VIN-0001 stays apart from them."""

TripLogFormat = Literal["csv.gz", "parquet"]


@dataclass(frozen=True, slots=True)
class SimulatedFleet:
    """What `simulate_fleet` wrote."""

    trip_log: Path
    claims: Path
    vehicles: Path
    n_vehicles: int
    n_trips: int
    """Trips in the log, all vehicles together."""
    n_frames: int
    """Rows of the trip log."""
    n_claims: int
    counts: dict[str, TransitionCounts]
    """Each vehicle's simulated transitions, what the service should count from the log."""


def simulate_fleet(
    out_dir: Path,
    *,
    n_vehicles: int,
    trips_per_vehicle: int,
    seed: int,
    trip_log_format: TripLogFormat = "csv.gz",
) -> SimulatedFleet:
    """Simulate `n_vehicles` vehicles of `trips_per_vehicle` trips each and write their trip
    log, claims and true parameters into `out_dir` (created if needed)."""
    if n_vehicles < 1:
        raise ValueError(f"n_vehicles must be >= 1, not {n_vehicles}")
    if trips_per_vehicle < 1:
        raise ValueError(f"trips_per_vehicle must be >= 1, not {trips_per_vehicle}")
    space = StateSpace.from_config()
    ttc_of_state = _ttc_of_state(space)
    rng = np.random.default_rng(seed)
    trip_of_frame: list[np.ndarray] = []  # the fleet's trip number of each frame
    frame_in_trip: list[np.ndarray] = []
    state_of_frame: list[np.ndarray] = []
    trip_densities: list[np.ndarray] = []
    claim_rows: list[list[str]] = []
    vehicle_rows: list[list[str]] = []
    n_claims = 0
    counts: dict[str, TransitionCounts] = {}
    vehicle_ids = [f"VIN-{FIRST_VEHICLE_NUMBER + index}" for index in range(n_vehicles)]
    for index, vehicle_id in enumerate(vehicle_ids):
        gamma, theta = rng.beta(6.0, 14.0), rng.beta(4.0, 6.0)
        alpha, beta = float(gamma * theta), float(gamma * (1.0 - theta))
        chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=P0, p3=P3)
        trips = simulate_trips(chain, trips_per_vehicle, seed=int(rng.integers(2**32)))
        counts[vehicle_id] = trips.counts()
        trip_densities.append(rng.integers(10, 41, size=trips_per_vehicle))
        lengths = np.diff(trips.offsets)
        frame = trips.states != space.terminal_state  # T is where a trip ends, not a frame
        trip_of_frame.append(
            (np.repeat(np.arange(trips.n_trips), lengths) + index * trips.n_trips)[frame]
        )
        frame_in_trip.append(
            (np.arange(trips.states.size) - np.repeat(trips.offsets[:-1], lengths))[frame]
        )
        state_of_frame.append(trips.states[frame])
        h0 = exit_analysis(chain).h0
        exposure_trips = int(rng.integers(1000, 2000))
        claim_count = int(rng.poisson(CLAIMS_PER_CRASH * exposure_trips * h0))
        shape = 1.0 / SEVERITY_CV**2
        amounts = rng.gamma(shape, SEVERITY_MEAN / shape, size=claim_count)
        n_claims += claim_count
        claim_rows.append(
            [
                vehicle_id,
                f"{CLAIMS_YEAR}-01-01",
                f"{CLAIMS_YEAR}-12-31",
                str(exposure_trips),
                str(claim_count),
                json.dumps([round(float(amount), 2) for amount in amounts]),
            ]
        )
        vehicle_rows.append([vehicle_id, *(f"{value:.6g}" for value in (alpha, beta, P0, P3, h0))])
    out_dir.mkdir(parents=True, exist_ok=True)
    trip_log = out_dir / f"trips.{trip_log_format}"
    trip_ids = [
        f"{vehicle}-trip-{trip:03d}" for vehicle in vehicle_ids for trip in range(trips_per_vehicle)
    ]
    trip_numbers = np.concatenate(trip_of_frame)
    columns = {
        "vehicle_id": (trip_numbers // trips_per_vehicle, vehicle_ids),
        "trip_id": (trip_numbers, trip_ids),
        "t_s": np.round(np.concatenate(frame_in_trip) * space.frame_period_s, 4),
        "ttc_s": ttc_of_state[np.concatenate(state_of_frame)],
        "density_veh_per_km": np.concatenate(trip_densities)[trip_numbers].astype(np.float64),
    }
    n_frames = _write_trip_log(trip_log, trip_log_format, columns)
    claims = out_dir / f"claims-{CLAIMS_YEAR}.csv"
    _write_csv(
        claims,
        [
            "vehicle_id",
            "period_start",
            "period_end",
            "exposure_trips",
            "claim_count",
            "claim_amounts",
        ],
        claim_rows,
    )
    vehicles = out_dir / "vehicles.csv"
    _write_csv(vehicles, ["vehicle_id", "alpha", "beta", "p0", "p3", "h0"], vehicle_rows)
    return SimulatedFleet(
        trip_log=trip_log,
        claims=claims,
        vehicles=vehicles,
        n_vehicles=n_vehicles,
        n_trips=n_vehicles * trips_per_vehicle,
        n_frames=n_frames,
        n_claims=n_claims,
        counts=counts,
    )


def _ttc_of_state(space: StateSpace) -> np.ndarray:
    """A TTC for each state 0..D+1: NaN (no leader) for free driving, the midpoint of each
    risk state's TTC interval, 0.1 s (below the deadline) for the crash state."""
    edges = space.ttc_edges_s
    midpoints = 0.5 * (edges[:-1] + edges[1:])
    return np.concatenate([[np.nan], np.round(midpoints, 6), [0.1]])


def _write_trip_log(
    path: Path,
    trip_log_format: TripLogFormat,
    columns: dict[str, Any],
) -> int:
    """Write the log; a key column is given as (index of each row, the distinct values)."""
    import pyarrow as pa
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    arrays = {}
    for name, column in columns.items():
        if isinstance(column, tuple):
            indices, values = column
            dictionary = pa.DictionaryArray.from_arrays(pa.array(indices, pa.int32()), values)
            arrays[name] = dictionary.dictionary_decode()
        else:
            arrays[name] = pa.array(column, from_pandas=True)  # NaN is null (no leader)
    table = pa.table(arrays)
    if trip_log_format == "parquet":
        pq.write_table(table, path)
    else:
        text = io.BytesIO()
        text.write((",".join(table.column_names) + "\n").encode())
        options = pa_csv.WriteOptions(include_header=False, quoting_style="none")
        pa_csv.write_csv(table, text, options)
        # mtime=0: the same seed gives the same bytes; level 1: a fifth of the time of level 6
        path.write_bytes(gzip.compress(text.getvalue(), compresslevel=1, mtime=0))
    return int(table.num_rows)


def _write_csv(path: Path, header: list[str], rows: list[list[str]]) -> None:
    with path.open("w", encoding="utf-8", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(rows)
