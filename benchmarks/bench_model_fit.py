"""What the goodness of fit costs the service (docs/model.md, section 13): the fit blocks beside
posting a 100,000-frame trip, and the fit route with drift for a vehicle of 10,000 trips.

    python -m benchmarks.bench_model_fit [--repeats 7] [--trips 10000] [--database-url URL]

* Posting: each run posts a new 100,000-frame columnar trip (in process, through the ASGI
  app on a fresh SQLite database) and times the request; beside it, the time of
  `model_fit.fit_blocks` on the counts the vehicle has then, the part of the refit the blocks
  add. The blocks are computed at every refit and never per quote, so the quote path is
  unchanged.
* The fit route: a vehicle whose 10,000 trips are inserted directly (each with its own
  11 x 11 counts, as a posted trip stores them) and GET /v1/vehicles/{id}/fit timed, drift
  included (it reads every trip's counts).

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
from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from app.config import Settings
from app.db.engine import make_engine
from app.db.tables import Tenant, Trip, Vehicle
from app.main import create_app
from app.services.codec import counts_to_json, space_to_json
from app.services.model_fit import fit_blocks
from app.services.profiles import refit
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


def bench_fit_route(client: TestClient, url: str, n_trips: int, repeats: int) -> None:
    space = SPACE
    chain = RiskChain.from_parameters(space, alpha=0.1, beta=0.3, p0=0.9, p3=0.02)
    simulated = simulate_trips(chain, n_trips, seed=5)
    n = space.n_states
    matrices = []
    for index in range(n_trips):
        states = simulated.trip(index)
        matrix = np.zeros((n, n), dtype=np.int64)
        np.add.at(matrix, (states[:-1], states[1:]), 1)
        matrices.append(matrix.tolist())
    engine = make_engine(url)
    with engine.begin() as connection:
        tenant_id = connection.scalar(select(Tenant.id).where(Tenant.name == "default"))
        total = simulated.counts()
        vehicle_pk = connection.scalar(
            insert(Vehicle)
            .values(
                tenant_id=tenant_id,
                vehicle_id="history",
                state_space=space_to_json(space),
                counts=counts_to_json(total),
                profile_version=0,
            )
            .returning(Vehicle.id)
        )
        connection.execute(
            insert(Trip),
            [
                {
                    "vehicle_pk": vehicle_pk,
                    "trip_id": f"t-{index}",
                    "content_sha256": "0" * 64,
                    "summary": {"trip_id": f"t-{index}", "transition_counts": matrix},
                }
                for index, matrix in enumerate(matrices)
            ],
        )

    with Session(engine) as session, session.begin():
        vehicle = session.get_one(Vehicle, vehicle_pk)
        refit(session, vehicle)
    engine.dispose()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        answer = client.get("/v1/vehicles/history/fit", headers=HEADERS)
        times.append(time.perf_counter() - start)
        assert answer.status_code == 200, answer.text
    drift = answer.json()["drift"]
    print(
        f"GET fit, {n_trips:,} trips        {_summary(times)}   "
        f"(drift G = {drift['g_statistic']:.1f}, df {drift['df']})"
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
