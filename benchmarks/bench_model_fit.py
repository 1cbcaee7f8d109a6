"""What the goodness of fit costs the service (docs/model.md, section 13): the fit blocks beside
posting a 100,000-frame trip, and the fit route with drift for a vehicle of many trips.

    python -m benchmarks.bench_model_fit [--repeats 7] [--trips 10000] [--database-url URL]

* Posting: each run posts a new 100,000-frame columnar trip (in process, through the ASGI
  app on a fresh SQLite database) and times the request; beside it, the time of
  `model_fit.fit_blocks` on the counts the vehicle has then, the part of the refit the blocks
  add. The blocks are computed at every refit and never per quote, so the quote path is
  unchanged.
* The fit route: a vehicle whose `--trips` simulated trips (D = 8) are recorded directly, a
  thousand per transaction as a batch job records them (`repositories.insert_trips` and
  `trip_history.record_trips`), then GET /v1/vehicles/{id}/fit timed, drift included, and the
  growth of the process's resident memory during one request (its peak, reset before it,
  less what it held before).

Medians of `--repeats` runs, with the slowest.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.config import Settings
from app.db import repositories
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import Tenant, Vehicle
from app.main import create_app
from app.services import trip_history
from app.services.batch_apply import APPLY_GROUP_TRIPS
from app.services.count_records import pack_counts
from app.services.model_fit import fit_blocks
from app.services.profiles import refit
from app.services.stored_counts import counts_to_json
from app.services.vehicle_counts import lock_vehicle
from benchmarks.bench_service import trip_bodies
from models import RiskChain, StateSpace, TransitionCounts, simulate_trips

KEY = "bench-key-0123456789abcdef0123456789"
HEADERS = {"Authorization": f"Bearer {KEY}"}
SPACE = StateSpace.from_config()


def _summary(values: list[float]) -> str:
    return f"median {statistics.median(values) * 1e3:8.2f} ms   max {max(values) * 1e3:8.2f} ms"


def bench_posting(client: TestClient, repeats: int) -> None:
    frames = 100_000
    posts, blocks = [], []
    for body in trip_bodies(repeats, frames):
        start = time.perf_counter()
        answer = client.post(
            "/v1/vehicles/long/trips",
            content=body,
            headers={**HEADERS, "Content-Type": "application/json"},
        )
        posts.append(time.perf_counter() - start)
        assert answer.status_code == 201, answer.text
        profile = answer.json()["profile"]
        counts = TransitionCounts.from_matrix(
            StateSpace.from_config(), profile["transition_counts"]
        )
        start = time.perf_counter()
        fit_blocks(counts)
        blocks.append(time.perf_counter() - start)
    share = statistics.median(blocks) / statistics.median(posts)
    print(f"POST a {frames:,}-frame trip      {_summary(posts)}")
    print(f"  of which the fit blocks   {_summary(blocks)}   ({share:.1%} of the post)")


def _resident_kib() -> tuple[int, int]:
    """The process's resident memory now and at its peak, KiB (Linux)."""
    found = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            found[name] = int(value.split()[0])
    return found["VmRSS"], found["VmHWM"]


def record_history(url: str, n_trips: int) -> None:
    """A vehicle "history" of the default tenant with `n_trips` simulated trips, recorded a
    thousand per transaction, and its profile."""
    space = SPACE
    chain = RiskChain.from_parameters(space, alpha=0.1, beta=0.3, p0=0.9, p3=0.02)
    simulated = simulate_trips(chain, n_trips, seed=5)
    engine = make_write_engine(make_engine(url))
    sessions = make_session_factory(engine)
    with sessions.begin() as session:
        tenant_id = session.scalar(select(Tenant.id).where(Tenant.name == "default"))
        assert tenant_id is not None
        vehicle = lock_vehicle(session, tenant_id, "history", space)
        vehicle_pk = vehicle.id
    n = space.n_states
    for start in range(0, n_trips, APPLY_GROUP_TRIPS):
        matrices = np.zeros((min(APPLY_GROUP_TRIPS, n_trips - start), n, n), dtype=np.int64)
        for offset in range(matrices.shape[0]):
            states = simulated.trip(start + offset)
            np.add.at(matrices[offset], (states[:-1], states[1:]), 1)
        with sessions.begin() as session:
            repositories.insert_trips(
                session,
                [
                    {
                        "vehicle_pk": vehicle_pk,
                        "trip_id": f"t-{start + offset}",
                        "content_sha256": "0" * 64,
                        "summary": {"trip_id": f"t-{start + offset}"},
                        "counts": record,
                    }
                    for offset, record in enumerate(pack_counts(matrices))
                ],
            )
            trip_history.record_trips(session, vehicle_pk, space, matrices)
    with sessions.begin() as session:
        vehicle = session.get_one(Vehicle, vehicle_pk)
        vehicle.counts = counts_to_json(simulated.counts())
        refit(session, vehicle)
    engine.dispose()


def bench_fit_route(client: TestClient, url: str, n_trips: int, repeats: int) -> None:
    start = time.perf_counter()
    record_history(url, n_trips)
    recorded = time.perf_counter() - start
    times, growth = [], []
    for _ in range(repeats):
        Path("/proc/self/clear_refs").write_text("5")  # resets the peak (VmHWM)
        before, _ = _resident_kib()
        start = time.perf_counter()
        answer = client.get("/v1/vehicles/history/fit", headers=HEADERS)
        times.append(time.perf_counter() - start)
        growth.append(_resident_kib()[1] - before)
        assert answer.status_code == 200, answer.text
    drift = answer.json()["drift"]
    print(
        f"GET fit, {n_trips:,} trips        {_summary(times)}   "
        f"resident memory +{statistics.median(growth) / 1024:.1f} MiB (max "
        f"+{max(growth) / 1024:.1f})   (drift G = {drift['g_statistic']:.1f}, df {drift['df']}, "
        f"{drift['older_trips']:,} + {drift['newer_trips']:,} trips; recorded in {recorded:.0f} s)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--trips", type=int, default=10_000)
    parser.add_argument("--database-url", default=None, help="default: a new SQLite file")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        url = args.database_url or f"sqlite:///{Path(folder) / 'bench.db'}"
        settings = Settings(database_url=url, bootstrap_api_key=KEY)
        with TestClient(create_app(settings)) as client:
            print(f"database: {url.split('://')[0]}")
            bench_posting(client, args.repeats)
            bench_fit_route(client, url, args.trips, args.repeats)


if __name__ == "__main__":
    main()
