"""What a recorded trip stores on SQLite (docs/service.md, "Per-trip storage"): typical trips
posted through the service at D = 8 and D = 32, and the bytes their rows take.

    python -m benchmarks.bench_trip_storage [--trips 200] [--frames 18000]

A typical trip here is 20 minutes at 15 Hz (18,000 frames) of `benchmarks.synthetic`'s car
following, a few percent of its frames in the risk states. D = 32 is the largest a vehicle may
have by default (`RISKPRICING_MAX_INTERVALS`): sigma = 0.1 s over detect_s = 4.0 s, the finest
the 15 Hz frames allow. Reported per trip: the stored summary JSON and count record (their
mean lengths), the pages of the trips table and its index (SQLite's dbstat), the vehicle's
trip sums and checkpoints shared out over its trips, and the whole database (each post also
stores a profile version). Run at a commit before
migration 0007 (no `trips.counts`), the same script measures the dense JSON counts.
"""

from __future__ import annotations

import argparse
import sqlite3
import tempfile
from pathlib import Path

import orjson
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from benchmarks.synthetic import car_following_columns

KEY = "bench-key-0123456789abcdef0123456789"
HEADERS = {"Authorization": f"Bearer {KEY}"}
CONFIGS = {"D = 8": {}, "D = 32": {"detect_s": 4.0, "sigma_s": 0.1}}


def trip_bodies(n_trips: int, frames: int) -> list[bytes]:
    columns, starts = car_following_columns(n_trips * frames, n_trips, seed=3)
    bodies = []
    for i in range(n_trips):
        part = {
            name: [None if v != v else float(v) for v in values[starts[i] : starts[i + 1]]]
            for name, values in columns.items()
        }
        bodies.append(orjson.dumps({"trip_id": f"t-{i}", "frames": part}))
    return bodies


def measure(path: Path, label: str, config: dict[str, float], bodies: list[bytes]) -> None:
    url = f"sqlite:///{path}"
    with TestClient(create_app(Settings(database_url=url, bootstrap_api_key=KEY))) as client:
        # The vehicle gets its state space from a first (empty) state-counts post.
        created = client.post(
            "/v1/vehicles/car/state-counts",
            json={"config": config, "transitions": []},
            headers=HEADERS,
        )
        assert created.status_code == 201, created.text
        for body in bodies:
            answer = client.post(
                "/v1/vehicles/car/trips",
                content=body,
                headers={**HEADERS, "Content-Type": "application/json"},
            )
            assert answer.status_code == 201, answer.text
    with sqlite3.connect(path) as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        db.execute("VACUUM")
        columns = {row[1] for row in db.execute("PRAGMA table_info(trips)")}
        n = db.execute("SELECT count(*) FROM trips").fetchone()[0]
        summary = db.execute("SELECT avg(length(CAST(summary AS BLOB))) FROM trips").fetchone()[0]
        record = (
            db.execute("SELECT avg(length(counts)) FROM trips").fetchone()[0]
            if "counts" in columns
            else 0.0
        )
        pages = dict(db.execute("SELECT name, sum(pgsize) FROM dbstat GROUP BY name"))
        database = sum(pages.values())
    trips = pages.get("trips", 0) + pages.get("sqlite_autoindex_trips_1", 0)
    history = sum(
        size
        for name, size in pages.items()
        if name.startswith(("trip_sums", "drift_checkpoints", "sqlite_autoindex_drift"))
    )
    print(
        f"{label}: {n} trips   summary JSON {summary:7.0f} B   count record {record:5.0f} B   "
        f"trips table {trips / n:7.0f} B/trip   history {history / n:5.0f} B/trip   "
        f"database {database / n:7.0f} B/trip"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trips", type=int, default=200)
    parser.add_argument("--frames", type=int, default=18_000)
    args = parser.parse_args()
    bodies = trip_bodies(args.trips, args.frames)
    with tempfile.TemporaryDirectory() as folder:
        for index, (label, config) in enumerate(CONFIGS.items()):
            measure(Path(folder) / f"storage-{index}.db", label, config, bodies)


if __name__ == "__main__":
    main()
