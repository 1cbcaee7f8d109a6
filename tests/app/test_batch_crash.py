"""A batch worker killed mid-job: after a restart the job ends as an uninterrupted run would.

In its own module so that no other worker shares the database while it runs.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
from fastapi.testclient import TestClient
from sqlalchemy import update

from app.config import Settings
from app.db.base import utc_now
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import BatchJob
from app.services.batches import process_job
from app.services.job_queue import Claim, claim_job
from models import TransitionCounts
from tests.app.conftest import ROOT, new_tenant
from tests.app.test_batches import as_csv, log_rows
from tests.app.trips import SPACE


def _start_server(database_url: str, spool: Path, port: int) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "RISKPRICING_DATABASE_URL": database_url,
        "RISKPRICING_BATCH_DIR": str(spool),
        "RISKPRICING_BATCH_CHUNK_ROWS": "500",
        "RISKPRICING_BATCH_TRIP_MEMORY_MB": "0.01",  # two trips: the others go to scratch
        "RISKPRICING_BATCH_LEASE_S": "1",
        "RISKPRICING_BATCH_POLL_S": "0.05",
    }
    process = subprocess.Popen(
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
        cwd=ROOT,
        env=env,
    )
    for _ in range(300):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1).status_code == 200:
                return process
        except httpx.HTTPError:
            time.sleep(0.1)
    process.kill()
    raise RuntimeError("uvicorn did not start")


def test_killing_the_worker_mid_job_then_restarting_gives_the_same_result(
    database_url: str, client: TestClient, tmp_path: Path
) -> None:
    tenant = new_tenant(database_url)
    rows: list[dict[str, Any]] = []
    expected: dict[tuple[str, str], TransitionCounts] = {}
    for seed in range(5):  # enough rows that the job is caught half way
        more_rows, more = log_rows(seed=200 + 10 * seed)
        rows += [dict(r, vehicle_id=f"{r['vehicle_id']}-{seed}") for r in more_rows]
        expected.update({(f"{v}-{seed}", t): c for (v, t), c in more.items()})
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    base = f"http://127.0.0.1:{port}"
    server = _start_server(database_url, tmp_path / "spool", port)
    try:
        job = httpx.post(
            base + "/v1/batches",
            content=as_csv(rows),
            headers={**tenant.headers, "Content-Type": "text/csv"},
        ).json()
        for _ in range(2000):
            seen = httpx.get(f"{base}/v1/batches/{job['job_id']}", headers=tenant.headers).json()
            if seen["status"] != "queued":
                break
            time.sleep(0.005)
        server.kill()  # SIGKILL: no shutdown, the lease is left to run out
        server.wait(timeout=30)
        assert seen["status"] == "running", seen
        server = _start_server(database_url, tmp_path / "spool", port)
        for _ in range(600):
            done = httpx.get(f"{base}/v1/batches/{job['job_id']}", headers=tenant.headers).json()
            if done["status"] in ("succeeded", "failed"):
                break
            time.sleep(0.1)
        assert done["status"] == "succeeded", done
        assert done["attempts"] == 2
        # The upload and both attempts' scratch files are gone.
        assert list((tmp_path / "spool").iterdir()) == []
        for vehicle in {v for v, _ in expected}:
            total = sum(
                (c for (v, _), c in expected.items() if v == vehicle), TransitionCounts.zeros(SPACE)
            )
            profile = httpx.get(
                f"{base}/v1/vehicles/{vehicle}/profile", headers=tenant.headers
            ).json()
            assert profile["transition_counts"] == total.matrix.tolist(), vehicle
            assert profile["n_trips"] == 3
    finally:
        server.kill()
        server.wait(timeout=30)


def test_a_worker_whose_job_was_taken_over_stops_and_leaves_it_to_the_new_attempt(
    database_url: str, client: TestClient, settings: Settings
) -> None:
    """Worker A stalls past its lease; worker B takes the job over. When A goes on, its next
    save finds the job no longer its own: it stops, writes nothing and keeps the file."""
    tenant = new_tenant(database_url)
    rows, expected = log_rows(seed=301)
    job_id = client.post(
        "/v1/batches", content=as_csv(rows), headers={**tenant.headers, "Content-Type": "text/csv"}
    ).json()["job_id"]
    engine = make_engine(database_url)
    try:
        read, write = make_session_factory(engine), make_session_factory(make_write_engine(engine))
        with write.begin() as session:  # no other job of earlier tests is in the way
            session.execute(
                update(BatchJob)
                .where(BatchJob.job_id != job_id, BatchJob.status.in_(("queued", "running")))
                .values(status="failed")
            )
        first = claim_job(read, write, settings)
        assert first is not None
        with write.begin() as session:  # A's lease runs out
            job = session.get(BatchJob, first.job_pk)
            assert job is not None
            job.lease_until = utc_now() - timedelta(seconds=1)
        second = claim_job(read, write, settings)
        assert second == Claim(first.job_pk, first.attempt + 1)
        process_job(write, first, settings)
        seen = client.get(f"/v1/batches/{job_id}", headers=tenant.headers).json()
        assert (seen["status"], seen["attempts"], seen["progress"]["rows_read"]) == (
            "running",
            2,
            0,
        )
        assert client.get("/v1/vehicles/veh-1/profile", headers=tenant.headers).status_code == 404
        process_job(write, second, settings)
        done = client.get(f"/v1/batches/{job_id}", headers=tenant.headers).json()
    finally:
        engine.dispose()
    assert done["status"] == "succeeded", done
    assert done["progress"]["trips_applied"] == len(expected)
    assert done["progress"]["trips_duplicate"] == 0
