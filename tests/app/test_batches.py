"""Batch uploads: formats, gzip, chunk boundaries, bad rows, re-uploads, crash and resume."""

from __future__ import annotations

import gzip
import io
import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select
from sqlalchemy.exc import OperationalError

from app.config import Settings
from app.db import batch_jobs
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import BatchJob
from app.main import create_app
from app.services import batches, job_queue
from app.services.batch_counting import trips_in_memory
from app.services.job_queue import claim_job
from app.services.trip_store import TripStore
from app.services.uploads import delete_job_files
from models import Telemetry, TransitionCounts, count_trip
from tests.app.conftest import ROOT, LiveServer, TenantKey, new_tenant
from tests.app.trips import SPACE, simulated_trips

COLUMNS = [
    "vehicle_id",
    "trip_id",
    "t_s",
    "x_follow_m",
    "v_follow_mps",
    "x_lead_m",
    "v_lead_mps",
    "length_m",
    "ttc_s",
]


@pytest.fixture(scope="module")
def batch_client(
    settings: Settings, tmp_path_factory: pytest.TempPathFactory, client: TestClient
) -> Iterator[TestClient]:
    """The service with tiny chunks (every trip spans several), room for two open trips (the
    others are suspended to the job's scratch file and resumed, chunk after chunk), and a
    short lease."""
    small = settings.model_copy(
        update={
            "run_batch_worker": True,
            "batch_chunk_rows": 7,
            "batch_trip_memory_mb": 0.01,
            "batch_max_attempts": 2,
            "batch_lease_s": 1.0,
            "batch_poll_s": 0.05,
            "batch_dir": str(tmp_path_factory.mktemp("spool")),
        }
    )
    with TestClient(create_app(small), raise_server_exceptions=False) as test_client:
        yield test_client


def log_rows(seed: int) -> tuple[list[dict[str, Any]], dict[tuple[str, str], TransitionCounts]]:
    """Interleaved rows of several vehicles' simulated trips, and each trip's counts alone."""
    rows, expected = [], {}
    streams: list[list[dict[str, Any]]] = []
    for vehicle in ("veh-1", "veh-2"):
        for body in simulated_trips(3, seed=seed + len(streams)):
            frames = body["frames"]
            key = (vehicle, body["trip_id"])
            ttc = np.array([np.nan if v is None else v for v in frames["ttc_s"]])
            expected[key] = count_trip(
                Telemetry.from_columns(frames["t_s"], ttc_s=ttc), SPACE
            ).counts
            streams.append(
                [
                    {"vehicle_id": vehicle, "trip_id": body["trip_id"], "t_s": t, "ttc_s": v}
                    for t, v in zip(frames["t_s"], frames["ttc_s"], strict=True)
                ]
            )
    rng = np.random.default_rng(seed)
    while any(streams):
        live = [s for s in streams if s]
        rows.append(live[int(rng.integers(len(live)))].pop(0))
    return rows, expected


def as_csv(rows: list[dict[str, Any]]) -> bytes:
    lines = [",".join(COLUMNS)]
    for row in rows:
        lines.append(",".join("" if row.get(c) is None else str(row[c]) for c in COLUMNS))
    return ("\n".join(lines) + "\n").encode()


def as_ndjson(rows: list[dict[str, Any]]) -> bytes:
    return b"".join(json.dumps(row).encode() + b"\n" for row in rows)


def as_parquet(rows: list[dict[str, Any]]) -> bytes:
    table = pa.table(
        {
            "vehicle_id": [r["vehicle_id"] for r in rows],
            "trip_id": [r["trip_id"] for r in rows],
            "t_s": pa.array([r["t_s"] for r in rows], pa.float64()),
            "ttc_s": pa.array([r["ttc_s"] for r in rows], pa.float64()),
        }
    )
    sink = io.BytesIO()
    pq.write_table(table, sink, row_group_size=11)
    return sink.getvalue()


def upload(
    client: TestClient, tenant: TenantKey, body: bytes, media: str, **headers: str
) -> dict[str, Any]:
    response = client.post(
        "/v1/batches", content=body, headers={**tenant.headers, "Content-Type": media, **headers}
    )
    assert response.status_code in (200, 202), response.text
    assert response.headers["location"] == f"/v1/batches/{response.json()['job_id']}"
    return response.json()  # type: ignore[no-any-return]


def wait_for(client: TestClient, tenant: TenantKey, job_id: str, done: Any) -> dict[str, Any]:
    """The job once `done(job)` holds (polled for up to 20 s)."""
    for _ in range(400):
        job: dict[str, Any] = client.get(f"/v1/batches/{job_id}", headers=tenant.headers).json()
        if done(job):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id}: {job}")


def wait(client: TestClient, tenant: TenantKey, job_id: str) -> dict[str, Any]:
    """The job once it has finished."""
    return wait_for(client, tenant, job_id, lambda job: job["status"] in ("succeeded", "failed"))


def profile_counts(client: TestClient, tenant: TenantKey, vehicle: str) -> list[list[int]]:
    profile = client.get(f"/v1/vehicles/{vehicle}/profile", headers=tenant.headers).json()
    return profile["transition_counts"]  # type: ignore[no-any-return]


@pytest.mark.parametrize(
    ("media", "encode", "gzipped"),
    [
        ("text/csv", as_csv, False),
        ("text/csv", as_csv, True),
        ("application/x-ndjson", as_ndjson, False),
        ("application/x-ndjson", as_ndjson, True),
        ("application/vnd.apache.parquet", as_parquet, False),
    ],
)
def test_every_format_counts_each_trip_as_if_posted_alone(
    batch_client: TestClient, tenant: TenantKey, media: str, encode: Any, gzipped: bool
) -> None:
    rows, expected = log_rows(seed=61)
    body = encode(rows)
    headers = {"Content-Encoding": "gzip"} if gzipped else {}
    sent = gzip.compress(body) if gzipped else body
    job = wait(batch_client, tenant, upload(batch_client, tenant, sent, media, **headers)["job_id"])
    assert job["status"] == "succeeded", job["errors"]
    assert job["progress"]["trips_applied"] == job["progress"]["trips_seen"] == len(expected)
    assert job["progress"]["rows_read"] == len(rows)
    assert job["progress"]["bytes_read"] == len(sent)
    for vehicle in ("veh-1", "veh-2"):
        total = sum(
            (c for (v, _), c in expected.items() if v == vehicle), TransitionCounts.zeros(SPACE)
        )
        assert profile_counts(batch_client, tenant, vehicle) == total.matrix.tolist()


def test_the_tiny_budget_holds_two_trips_and_the_default_thousands(settings: Settings) -> None:
    tight = settings.model_copy(update={"batch_trip_memory_mb": 0.01})
    assert trips_in_memory(SPACE, tight) == 2
    assert trips_in_memory(SPACE, Settings()) > 3_000


def test_a_vehicle_with_more_trips_than_a_group_is_applied_group_by_group(
    batch_client: TestClient, tenant: TenantKey
) -> None:
    """This client's budget holds two trips, so trips are applied two at a time."""
    rows, expected = log_rows(seed=67)
    job = wait(
        batch_client, tenant, upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    )
    assert job["status"] == "succeeded", job["errors"]
    assert job["progress"]["trips_applied"] == len(expected)
    assert job["progress"]["vehicles_done"] == 2
    for vehicle in ("veh-1", "veh-2"):
        total = sum(
            (c for (v, _), c in expected.items() if v == vehicle), TransitionCounts.zeros(SPACE)
        )
        assert profile_counts(batch_client, tenant, vehicle) == total.matrix.tolist()
        # Three trips in groups of two: two transactions, two refits.
        history = batch_client.get(f"/v1/vehicles/{vehicle}/profiles", headers=tenant.headers)
        assert [p["n_trips"] for p in history.json()["items"]] == [3, 2]


def test_a_job_whose_own_work_fails_is_tried_again_then_failed(
    batch_client: TestClient, tenant: TenantKey, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An error of the job's own work (here a bug in storing its trips), not of its file nor
    of its environment: the job is run again at once, up to batch_max_attempts (2 here), then
    fails with the reason, and its files go: after the failure is committed (see the next
    test), so they are waited for, here made slow to go."""

    def broken(*_: object) -> None:
        raise RuntimeError("a bug")

    monkeypatch.setattr(TripStore, "put", broken)
    slow_deletion(monkeypatch, seconds=0.3)
    rows, _ = log_rows(seed=73)
    job_id = upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    job = wait(batch_client, tenant, job_id)
    assert job["status"] == "failed"
    assert (job["attempts"], job["failures"]) == (2, 2)
    reason = job["errors"][-1]["reason"]
    assert "failed 2 times" in reason
    assert "RuntimeError: a bug" in reason
    assert files_gone(batch_client, job_id)
    assert batch_client.get("/v1/vehicles/veh-1/profile", headers=tenant.headers).status_code == 404


def a_bug(*_: object) -> None:
    raise RuntimeError("a bug")


def slow_deletion(monkeypatch: pytest.MonkeyPatch, *, seconds: float) -> None:
    """Jobs' files take `seconds` to be deleted, as under a loaded machine."""
    real = delete_job_files

    def slow(upload: Path) -> None:
        time.sleep(seconds)
        real(upload)

    monkeypatch.setattr(batches, "delete_job_files", slow)


def files_gone(client: TestClient, job_id: str) -> bool:
    """Whether the upload and scratch files of an ended job are gone (waited for: they are
    deleted once its end is committed)."""
    engine = make_engine(client.app.state.settings.database_url)  # type: ignore[attr-defined]
    try:
        with engine.connect() as connection:
            path = connection.execute(
                select(BatchJob.path).where(BatchJob.job_id == job_id)
            ).scalar_one()
    finally:
        engine.dispose()
    name = Path(path).name
    for _ in range(200):
        if not any(p.name.startswith(name) for p in spool(client).iterdir()):
            return True
        time.sleep(0.05)
    return False


def test_a_jobs_end_is_committed_before_its_files_are_deleted(
    batch_client: TestClient, tenant: TenantKey, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The order is decided: when a job's files are deleted its end is committed, so a live
    job never lacks its upload (it could never run again); a crash between the two leaves
    files of no live job, which the sweep deletes. Checked for a failed and a succeeded job."""
    seen: list[tuple[str, bool]] = []
    real = delete_job_files
    engine = make_engine(batch_client.app.state.settings.database_url)  # type: ignore[attr-defined]

    def recording(path: Path) -> None:
        with engine.connect() as connection:
            status = connection.execute(
                select(BatchJob.status).where(BatchJob.path == str(path))
            ).scalar_one()
        seen.append((status, path.exists()))
        real(path)

    monkeypatch.setattr(batches, "delete_job_files", recording)
    rows, _ = log_rows(seed=75)
    done = wait(
        batch_client, tenant, upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    )
    assert done["status"] == "succeeded"
    with monkeypatch.context() as broken:
        broken.setattr(TripStore, "put", a_bug)
        failed = wait(
            batch_client,
            tenant,
            upload(batch_client, tenant, as_csv(log_rows(seed=76)[0]), "text/csv")["job_id"],
        )
    assert failed["status"] == "failed"
    engine.dispose()
    assert seen == [("succeeded", True), ("failed", True)]


def spool(client: TestClient) -> Path:
    return Path(client.app.state.settings.batch_dir)  # type: ignore[attr-defined]


def test_a_full_scratch_disk_gives_the_job_back_with_its_file_until_there_is_room(
    batch_client: TestClient, tenant: TenantKey, monkeypatch: pytest.MonkeyPatch
) -> None:
    """SQLite's own SQLITE_FULL (a scratch file held to one page): the environment's fault,
    so the job is given back, again and again, without a failure counted or its file lost;
    once there is room it succeeds."""
    real_create = TripStore._create

    def one_page(store: TripStore) -> None:
        real_create(store)
        store._db.execute("PRAGMA max_page_count = 2")

    monkeypatch.setattr(TripStore, "_create", one_page)
    rows, expected = [], {}
    for part in range(5):  # thirty trips: more than the table's one page holds
        more_rows, more = log_rows(seed=74 + 10 * part)
        rows += [dict(row, vehicle_id=f"{row['vehicle_id']}-{part}") for row in more_rows]
        expected.update({(f"{v}-{part}", t): c for (v, t), c in more.items()})
    job_id = upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    retried = wait_for(batch_client, tenant, job_id, lambda job: job["attempts"] >= 2)
    assert (retried["status"], retried["failures"]) in (("queued", 0), ("running", 0))
    assert "database or disk is full" in retried["errors"][0]["reason"]
    assert any(p.suffix == ".upload" for p in spool(batch_client).iterdir())
    monkeypatch.undo()
    done = wait(batch_client, tenant, job_id)
    assert (done["status"], done["failures"]) == ("succeeded", 0), done
    assert done["progress"]["trips_applied"] == len(expected)


def test_a_database_error_while_the_file_is_read_never_fails_the_job(
    batch_client: TestClient, tenant: TenantKey, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Defect: a progress save that met a database error used to mark the job failed ("the
    file could not be read") and delete its upload. Now the job is given back and succeeds."""
    real_save = job_queue.save_progress
    calls = [0]

    def flaky(*args: Any) -> None:
        calls[0] += 1
        if calls[0] == 2:
            raise OperationalError(
                "UPDATE batch_jobs", {}, Exception("server closed the connection")
            )
        real_save(*args)

    monkeypatch.setattr(job_queue, "save_progress", flaky)
    rows, expected = log_rows(seed=75)
    job = wait(
        batch_client, tenant, upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    )
    assert (job["status"], job["failures"]) == ("succeeded", 0), job
    assert job["attempts"] == 2
    assert job["progress"]["trips_applied"] + job["progress"]["trips_duplicate"] == len(expected)
    assert job["errors"][0]["attempt"] == 1
    assert "given back" in job["errors"][0]["reason"]


def test_a_multipart_upload_as_curl_sends_it(batch_client: TestClient, tenant: TenantKey) -> None:
    rows, expected = log_rows(seed=111)
    response = batch_client.post(
        "/v1/batches",
        files={"file": ("fleet-log.csv.gz", gzip.compress(as_csv(rows)), "application/gzip")},
        headers=tenant.headers,
    )
    assert response.status_code == 202, response.text
    assert response.json()["file_format"] == "csv"
    assert response.json()["compressed"] is True
    job = wait(batch_client, tenant, response.json()["job_id"])
    assert job["status"] == "succeeded", job["errors"]
    assert job["progress"]["trips_applied"] == len(expected)
    nothing = batch_client.post(
        "/v1/batches", files={"other": ("x.csv", b"a")}, headers=tenant.headers
    )
    assert nothing.status_code == 422


def test_bad_rows_fail_their_trip_with_the_line_and_good_trips_apply(
    batch_client: TestClient, tenant: TenantKey
) -> None:
    rows, expected = log_rows(seed=71)
    bad_at = 10
    bad = dict(rows[bad_at], ttc_s=-1.0)
    rows[bad_at] = bad
    job = wait(
        batch_client, tenant, upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    )
    assert job["status"] == "succeeded"
    assert job["errors"][0]["line"] == bad_at + 2  # header is line 1
    assert (job["errors"][0]["vehicle_id"], job["errors"][0]["trip_id"]) == (
        bad["vehicle_id"],
        bad["trip_id"],
    )
    assert job["progress"]["trips_failed"] == 1
    assert job["progress"]["trips_applied"] == len(expected) - 1
    assert job["progress"]["trips_seen"] == len(expected)  # the failed trip's later rows too


@pytest.mark.parametrize(
    ("media", "encode"), [("text/csv", as_csv), ("application/x-ndjson", as_ndjson)]
)
def test_a_row_with_an_empty_vehicle_id_is_reported_not_given_a_vehicle(
    batch_client: TestClient, tenant: TenantKey, media: str, encode: Any
) -> None:
    rows, expected = log_rows(seed=77)
    rows[12] = dict(rows[12], vehicle_id="")
    job = wait(batch_client, tenant, upload(batch_client, tenant, encode(rows), media)["job_id"])
    assert job["status"] == "succeeded"
    assert job["errors"] == [
        {
            "line": 12 + (2 if media == "text/csv" else 1),
            "reason": "vehicle_id and trip_id are required",
        }
    ]
    assert job["progress"]["trips_applied"] == job["progress"]["trips_seen"] == len(expected)


@pytest.mark.parametrize("bad_id", ["veh 1", "..", "."])
def test_a_trip_whose_ids_are_not_identifiers_fails_at_its_first_row(
    batch_client: TestClient, tenant: TenantKey, bad_id: str
) -> None:
    """As in the API's paths: a vehicle named "veh 1" could never be read back, nor one named
    "." or ".." (clients and proxies normalise such path segments away)."""
    rows, expected = log_rows(seed=79)
    key = (rows[12]["vehicle_id"], rows[12]["trip_id"])
    mine = [i for i, row in enumerate(rows) if (row["vehicle_id"], row["trip_id"]) == key]
    for i in mine:
        rows[i] = dict(rows[i], vehicle_id=bad_id)
    job = wait(
        batch_client, tenant, upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    )
    assert job["status"] == "succeeded"
    assert job["errors"] == [
        {
            "line": mine[0] + 2,
            "vehicle_id": bad_id,
            "trip_id": key[1],
            "reason": "vehicle_id and trip_id must be identifiers: 1 to 128 of "
            "A-Z a-z 0-9 . _ : -, not only dots",
        }
    ]
    assert job["progress"]["trips_failed"] == 1
    assert job["progress"]["trips_applied"] == len(expected) - 1
    assert job["progress"]["trips_seen"] == len(expected)


def test_strict_mode_rejects_the_whole_file(batch_client: TestClient, tenant: TenantKey) -> None:
    rows, _ = log_rows(seed=81)
    rows[5] = dict(rows[5], ttc_s=-2.0)
    response = batch_client.post(
        "/v1/batches?strict=true",
        content=as_csv(rows),
        headers={**tenant.headers, "Content-Type": "text/csv"},
    )
    job = wait(batch_client, tenant, response.json()["job_id"])
    assert job["status"] == "failed"
    assert job["progress"]["trips_applied"] == 0
    assert batch_client.get("/v1/vehicles/veh-1/profile", headers=tenant.headers).status_code == 404


def test_the_same_file_again_counts_nothing_twice(
    batch_client: TestClient, tenant: TenantKey
) -> None:
    rows, expected = log_rows(seed=91)
    body = as_csv(rows)
    first = wait(batch_client, tenant, upload(batch_client, tenant, body, "text/csv")["job_id"])
    counts = profile_counts(batch_client, tenant, "veh-1")
    again = wait(batch_client, tenant, upload(batch_client, tenant, body, "text/csv")["job_id"])
    assert first["status"] == again["status"] == "succeeded"
    assert again["progress"]["trips_duplicate"] == len(expected)
    assert profile_counts(batch_client, tenant, "veh-1") == counts
    keyed = upload(batch_client, tenant, body, "text/csv", **{"Idempotency-Key": "log-1"})
    assert (
        upload(batch_client, tenant, body, "text/csv", **{"Idempotency-Key": "log-1"})["job_id"]
        == keyed["job_id"]
    )
    other = batch_client.post(
        "/v1/batches",
        content=body + b"veh-9,t,0,,,,,,\n",
        headers={**tenant.headers, "Content-Type": "text/csv", "Idempotency-Key": "log-1"},
    )
    assert other.status_code == 422


def test_a_job_whose_worker_died_is_taken_over_with_the_same_result(
    batch_client: TestClient, settings: Settings, tenant: TenantKey
) -> None:
    rows, expected = log_rows(seed=101)
    # Stop this app's worker from seeing the job by claiming it first, as a worker that then
    # dies would: the lease (1 s here) runs out and the live worker takes the job over.
    engine = make_engine(settings.database_url)
    sessions = make_session_factory(make_write_engine(engine))
    job_id = upload(batch_client, tenant, as_csv(rows), "text/csv")["job_id"]
    claim_job(
        make_session_factory(engine), sessions, settings.model_copy(update={"batch_lease_s": 1.0})
    )
    engine.dispose()
    job = wait(batch_client, tenant, job_id)
    assert job["status"] == "succeeded"
    assert job["attempts"] >= 1
    total = sum(
        (c for (v, _), c in expected.items() if v == "veh-2"), TransitionCounts.zeros(SPACE)
    )
    assert profile_counts(batch_client, tenant, "veh-2") == total.matrix.tolist()


def test_uploads_need_a_key_a_known_format_and_stay_in_their_tenant(
    batch_client: TestClient, tenant: TenantKey, database_url: str
) -> None:
    assert (
        batch_client.post(
            "/v1/batches", content=b"x", headers={"Content-Type": "text/csv"}
        ).status_code
        == 401
    )
    wrong = batch_client.post(
        "/v1/batches", content=b"x", headers={**tenant.headers, "Content-Type": "application/pdf"}
    )
    assert wrong.status_code == 415
    job = upload(batch_client, tenant, as_csv(log_rows(seed=3)[0]), "text/csv")
    other = new_tenant(database_url)
    assert (
        batch_client.get(f"/v1/batches/{job['job_id']}", headers=other.headers).status_code == 404
    )


def test_the_upload_command_follows_the_job_to_its_summary(
    live_server: LiveServer, batch_client: TestClient, tmp_path: Path
) -> None:
    # The live server takes the upload; batch_client's worker (same database) runs the job.
    tenant = new_tenant(live_server.database_url)
    rows, expected = log_rows(seed=121)
    log = tmp_path / "fleet.csv.gz"
    log.write_bytes(gzip.compress(as_csv(rows)))
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "upload", str(log), "--url", live_server.url],
        env={**os.environ, "RISKPRICING_API_KEY": tenant.key},
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert "succeeded" in result.stderr
    assert f"{len(expected)} trips applied" in result.stderr
    assert "uploading" in result.stderr
    assert "\r" not in result.stderr  # not a terminal: plain lines


def test_two_uploads_racing_with_one_key_make_one_job_and_a_409(
    batch_client: TestClient, tenant: TenantKey, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The second of two concurrent uploads with one Idempotency-Key does not find the first's
    job (not committed yet when it looked): its insert meets the unique key, and it is a 409
    to retry (the retry gets the job), with its own file deleted."""
    body = as_csv(log_rows(seed=76)[0])
    first = upload(batch_client, tenant, body, "text/csv", **{"Idempotency-Key": "race"})
    monkeypatch.setattr(batch_jobs, "get_job_by_idempotency_key", lambda *_: None)
    uploads_before = {p.name for p in spool(batch_client).glob("*.upload")}
    second = batch_client.post(
        "/v1/batches",
        content=body,
        headers={**tenant.headers, "Content-Type": "text/csv", "Idempotency-Key": "race"},
    )
    assert second.status_code == 409, second.text
    assert second.json()["errors"][0]["field"] == "Idempotency-Key"
    assert {p.name for p in spool(batch_client).glob("*.upload")} <= uploads_before  # its own went
    monkeypatch.undo()
    again = upload(batch_client, tenant, body, "text/csv", **{"Idempotency-Key": "race"})
    assert again["job_id"] == first["job_id"]


def test_a_multipart_upload_over_the_limit_is_a_413_while_it_is_read(
    settings: Settings, client: TestClient, tenant: TenantKey, tmp_path: Path
) -> None:
    small = settings.model_copy(update={"max_batch_bytes": 4096, "batch_dir": str(tmp_path)})
    with TestClient(create_app(small), raise_server_exceptions=False) as limited:
        response = limited.post(
            "/v1/batches",
            files={"file": ("log.csv", b"vehicle_id,trip_id,t_s\n" + b"v,t,0\n" * 5000)},
            headers=tenant.headers,
        )
    assert response.status_code == 413, response.text
    assert list(tmp_path.iterdir()) == []
