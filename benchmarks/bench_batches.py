"""End-to-end batch ingestion: a 10-million-frame trip log, uploaded and ingested.

    python -m benchmarks.bench_batches [--frames 10000000] [--trips 1000] [--formats parquet csv]

For each format it writes the log (vehicle_id, trip_id and the telemetry columns; 50 vehicles,
trips back to back), times pyarrow's own streaming read of the file in this process, then
starts one uvicorn worker on a fresh SQLite database, uploads the file (streamed) and polls the
job until it has finished: the end-to-end rate is rows / (upload + job). Peak memory is the
server's VmHWM (peak resident set) from /proc.
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pa_csv
import pyarrow.parquet as pq

from benchmarks.synthetic import car_following_columns

KEY = "bench-key-0123456789abcdef0123456789"
MEDIA = {"csv": "text/csv", "parquet": "application/vnd.apache.parquet"}


def write_log(path: Path, file_format: str, frames: int, trips: int) -> None:
    columns, starts = car_following_columns(frames, trips, seed=3)
    trip_of_row = np.repeat(np.arange(trips, dtype=np.int64), np.diff(starts))
    table = pa.table(
        {
            "vehicle_id": pc.cast(pa.array(trip_of_row % 50), pa.string()),
            "trip_id": pc.cast(pa.array(trip_of_row), pa.string()),
            **{name: pa.array(values) for name, values in columns.items()},
        }
    )
    if file_format == "csv":
        pa_csv.write_csv(table, path)
    else:
        pq.write_table(table, path, row_group_size=262_144)


def pyarrow_read_rate(path: Path, file_format: str) -> float:
    start = time.perf_counter()
    rows = 0
    if file_format == "csv":
        for batch in pa_csv.open_csv(path, read_options=pa_csv.ReadOptions(block_size=1 << 24)):
            rows += batch.num_rows
    else:
        for batch in pq.ParquetFile(path).iter_batches(batch_size=262_144):
            rows += batch.num_rows
    return rows / (time.perf_counter() - start)


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def run(file_format: str, frames: int, trips: int, workdir: Path) -> None:
    log = workdir / f"log.{file_format}"
    write_log(log, file_format, frames, trips)
    read_rate = pyarrow_read_rate(log, file_format)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = {
        **os.environ,
        # A fresh database per format: the second run must not find its trips recorded.
        "RISKPRICING_DATABASE_URL": f"sqlite:///{workdir / f'bench-{file_format}.db'}",
        "RISKPRICING_BOOTSTRAP_API_KEY": KEY,
        "RISKPRICING_BATCH_DIR": str(workdir / "spool"),
    }
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "app.main:app",
            "--port",
            str(port),
            "--log-level",
            "warning",
        ],
        env=env,
    )
    base = f"http://127.0.0.1:{port}"
    headers = {"Authorization": f"Bearer {KEY}"}
    try:
        for _ in range(300):
            try:
                if httpx.get(base + "/healthz").status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.1)
        start = time.perf_counter()

        def body() -> object:
            with log.open("rb") as file:
                while chunk := file.read(1 << 20):
                    yield chunk

        with httpx.Client(base_url=base, headers=headers, timeout=600) as http:
            job = http.post(
                "/v1/batches",
                content=body(),  # type: ignore[arg-type]
                headers={"Content-Type": MEDIA[file_format]},
            ).json()
            upload_s = time.perf_counter() - start
            while job["status"] in ("queued", "running"):
                time.sleep(0.02)
                job = http.get(f"/v1/batches/{job['job_id']}").json()
        elapsed = time.perf_counter() - start
        peak = peak_rss_mb(server.pid)
    finally:
        server.terminate()
        server.wait(timeout=60)
    rows = job["progress"]["rows_read"]
    rate = rows / elapsed
    print(
        f"{file_format:8s} {log.stat().st_size / 1e6:9,.0f} MB  {job['status']:9s} "
        f"{rows:>12,} rows, {job['progress']['trips_applied']} trips applied  "
        f"end-to-end {rate / 1e6:5.2f} M rows/s  "
        f"pyarrow read {read_rate / 1e6:5.2f} M rows/s  ({100 * rate / read_rate:3.0f}%)  "
        f"server peak RSS {peak:6.0f} MB  (upload {upload_s:.2f} s, read "
        f"{job['progress']['read_s']} s, apply {job['progress']['apply_s']} s)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10_000_000)
    parser.add_argument("--trips", type=int, default=1_000)
    parser.add_argument("--formats", nargs="+", default=["parquet", "csv"])
    args = parser.parse_args()
    workdir = Path(tempfile.mkdtemp(prefix="riskpricing-batches-"))
    try:
        for file_format in args.formats:
            run(file_format, args.frames, args.trips, workdir)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
