"""Cold and warm quotes through the whole app, in process: CPU time and instructions per quote.

    python -m benchmarks.bench_cold_quotes [--vehicles 50] [--warm 300]

A fresh SQLite database, `--vehicles` vehicles with thin counts, a fleet prior over them and
an EUR calibration (as `bench_service` makes them); ten vehicles quoted first (what a process
does once), then every other vehicle quoted once (cold: its profile parsed, its posterior
integrated, its band drawn, each memo entry counted), then one vehicle `--warm` times (warm:
the memos' lookups). It prints this process's CPU time per quote and the wall time's median.

Over the event loop's thread and the others alike, CPU time is less disturbed by a loaded
machine than wall time, but still by its neighbours; instruction counts are not. For them:

    CALLGRIND=1 valgrind --tool=callgrind --instr-atstart=no \\
        python -m benchmarks.bench_cold_quotes --vehicles 50

counts the cold quotes alone (the script switches callgrind's instrumentation on and off
around them, and ends there); compare two trees by running each with its own PYTHONPATH.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time
from typing import cast

import httpx
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from benchmarks.bench_service import KEY, QUOTE, activate_prior_and_calibration

#: Vehicles quoted before the cold ones are measured: what a process pays once.
FIRST = 10


def _callgrind(switch: str) -> None:
    if os.environ.get("CALLGRIND"):
        subprocess.run(["callgrind_control", "-i", switch, str(os.getpid())], check=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vehicles", type=int, default=50)
    parser.add_argument("--warm", type=int, default=300)
    args = parser.parse_args()
    if args.vehicles <= FIRST + 1:
        parser.error(f"--vehicles must be more than {FIRST + 1}")
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(
            database_url=f"sqlite:///{tmp}/bench.db",
            bootstrap_api_key=KEY,
            batch_dir=f"{tmp}/spool",
            run_batch_worker=False,
        )
        with TestClient(create_app(settings)) as client:
            client.headers["Authorization"] = f"Bearer {KEY}"
            ids = [f"cold-{index}" for index in range(args.vehicles)]
            # TestClient has httpx.Client's interface (not its class, in starlette's httpx2).
            activate_prior_and_calibration(cast(httpx.Client, client), ids)
            for vehicle_id in ids[:FIRST]:
                client.post("/v1/quotes", json={**QUOTE, "vehicle_id": vehicle_id})
            cold_ids = ids[FIRST:]
            cold: list[float] = []
            _callgrind("on")
            started = time.process_time()
            for vehicle_id in cold_ids:
                begun = time.perf_counter()
                answer = client.post("/v1/quotes", json={**QUOTE, "vehicle_id": vehicle_id})
                cold.append(time.perf_counter() - begun)
                answer.raise_for_status()
            cold_cpu = (time.process_time() - started) / len(cold_ids)
            _callgrind("off")
            if os.environ.get("CALLGRIND"):
                print(f"{len(cold_ids)} cold quotes counted")
                return
            warm: list[float] = []
            started = time.process_time()
            for _ in range(args.warm):
                begun = time.perf_counter()
                client.post("/v1/quotes", json={**QUOTE, "vehicle_id": ids[0]}).raise_for_status()
                warm.append(time.perf_counter() - begun)
            warm_cpu = (time.process_time() - started) / args.warm
    print(f"{len(cold_ids)} cold quotes, {args.warm} warm, in process (TestClient, SQLite)")
    print(
        f"cold: CPU {cold_cpu * 1e3:.2f} ms a quote, wall median "
        f"{statistics.median(cold) * 1e3:.2f} ms"
    )
    print(
        f"warm: CPU {warm_cpu * 1e3:.3f} ms a quote, wall median "
        f"{statistics.median(warm) * 1e3:.3f} ms"
    )


if __name__ == "__main__":
    main()
