"""Tenants take turns at the batch workers: a claim serves the tenant served least recently, and
a running job gives its job back at a save while another tenant's job waits, then goes on from
there (parked in its worker, or from the point it kept) with nothing counted twice, and without
a crash or a failure counted. A job alone is never given back; two long jobs alternate.

Jobs run in process here as a worker runs them (`process_job`, parked attempts held by job);
the last test runs them in a real service.
"""

from __future__ import annotations

import gzip
import threading
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db.engine import make_engine
from app.db.tables import BatchJob, Tenant
from app.services import job_queue
from app.services.batches import Parked, process_job
from app.services.job_queue import JobRun, claim_job
from app.services.uploads import delete_job_files
from tests.app.conftest import Sessions, TenantKey, new_tenant
from tests.app.service_process import ServiceProcess
from tests.app.test_batch_faults import (
    assert_counted_once,
    fail_other_jobs,
    fleet_log,
    many_vehicles_log,
    read_job,
    wait_done,
)


@pytest.fixture
def turns(settings: Settings) -> Settings:
    """Saves every 0.05 s (a quarter of a 0.2 s lease), so that a log of a few thousand rows
    read in chunks of 50 has many, with room for two open trips."""
    return settings.model_copy(
        update={"batch_chunk_rows": 50, "batch_trip_memory_mb": 0.01, "batch_lease_s": 0.2}
    )


def upload(client: TestClient, tenant: TenantKey, body: bytes) -> str:
    """Queue a CSV log (the client's service runs no worker); the job's id."""
    response = client.post(
        "/v1/batches", content=body, headers={**tenant.headers, "Content-Type": "text/csv"}
    )
    assert response.status_code == 202, response.text
    job_id: str = response.json()["job_id"]
    return job_id


def job_row(read: sessionmaker[Session], job_id: str) -> BatchJob:
    with read.begin() as session:
        job = session.scalars(select(BatchJob).where(BatchJob.job_id == job_id)).one()
        session.expunge(job)
    return job


def tenant_of(read: sessionmaker[Session], job_pk: int) -> str:
    with read.begin() as session:
        name: str = session.scalars(
            select(Tenant.name)
            .join(BatchJob, BatchJob.tenant_id == Tenant.id)
            .where(BatchJob.id == job_pk)
        ).one()
    return name


def files_of(job: BatchJob) -> list[str]:
    """The job's upload and scratch files still on disk."""
    upload_file = Path(job.path)
    return sorted(p.name for p in upload_file.parent.glob(upload_file.name + "*"))


def run_queue(
    sessions: Sessions, settings: Settings, *, park: bool = True, first: Parked | None = None
) -> list[str]:
    """Run the queued jobs as a worker does, parking the attempts given back for another
    tenant's turn (or, `park` False, dropping them: the next attempt resumes from the point
    kept); the tenants claimed, in order."""
    read, write = sessions
    parked: dict[int, Parked] = {}
    if first is not None:
        parked[first.attempt.claim.job_pk] = first
    claimed = []
    while (claim := claim_job(read, write, settings)) is not None:
        claimed.append(tenant_of(read, claim.job_pk))
        now_parked = process_job(write, claim, settings, parked=parked.pop(claim.job_pk, None))
        if now_parked is not None and park:
            parked[claim.job_pk] = now_parked
        elif now_parked is not None:
            now_parked.drop()
    for left in parked.values():
        left.drop()
    return claimed


def with_keyless_row(body: bytes, at: int) -> tuple[bytes, int]:
    """The CSV with a row without vehicle_id inserted as data row `at`, and its line."""
    lines = body.split(b"\n")
    lines.insert(at + 1, b",t,0,,,,,,")
    return b"\n".join(lines), at + 2


def test_the_claim_serves_the_tenant_served_least_recently(
    client: TestClient, sessions: Sessions, settings: Settings, database_url: str
) -> None:
    """Tenant A queues three jobs, then B and C one each: B and C are served between A's
    first and second, not after all of A's (FIFO by id made them wait for A's queue)."""
    read, write = sessions
    a, b, c = (new_tenant(database_url) for _ in range(3))
    body = b"vehicle_id,trip_id,t_s,ttc_s\nv,t,0,2.5\n"
    jobs = [upload(client, who, body) for who in (a, a, a, b, c)]
    fail_other_jobs(write, *jobs)
    served = []
    while (claim := claim_job(read, write, settings)) is not None:
        served.append(tenant_of(read, claim.job_pk))
        job_queue.finish(write, claim, JobRun(), failed=False)
    for job_id in jobs:
        delete_job_files(Path(job_row(read, job_id).path))
    assert served == [a.name, b.name, c.name, a.name, a.name]


@pytest.mark.parametrize(
    ("log", "way"),
    [
        ("read", "parked"),
        ("read", "dropped"),
        ("read", "stopping"),
        ("apply", "dropped"),
    ],
)
def test_a_job_given_back_for_another_tenant_goes_on_as_an_uninterrupted_run(
    client: TestClient,
    sessions: Sessions,
    turns: Settings,
    database_url: str,
    log: str,
    way: str,
) -> None:
    """A's long job (mostly reading, or mostly applying: 120 vehicles) gives its job back at a
    save once B's small job is queued; the next claim is B's. A then goes on: in its worker,
    where it stood (parked), or from the point it kept (dropped, or given back for a
    shutdown: its counted rows are read again, not counted). It ends as an uninterrupted run
    would: every trip counted once, its progress and report those of the whole file, no
    failure and no crash counted, no file left."""
    read, write = sessions
    if log == "apply":  # reading is not what this log is for
        turns = turns.model_copy(update={"batch_chunk_rows": 500})
    a, b = new_tenant(database_url), new_tenant(database_url)
    body, expected = fleet_log(parts=2) if log == "read" else many_vehicles_log()
    body, bad_line = with_keyless_row(body, at=body.count(b"\n") // 3)
    small, _ = fleet_log(parts=1)
    a_job = upload(client, a, body)
    fail_other_jobs(write, a_job)

    def b_uploads() -> str:
        return upload(client, b, small[: small.index(b"\n", 200) + 1])  # a few rows

    first = claim_job(read, write, turns)
    assert first is not None
    stopping = threading.Event()
    if way == "stopping":  # B comes later: A is stopped, not given back for B's turn
        threading.Timer(0.3, stopping.set).start()
    else:
        b_job = b_uploads()
    held = process_job(write, first, turns, stopping)
    if way == "stopping":
        b_job = b_uploads()
    given_back = job_row(read, a_job)
    assert (given_back.status, given_back.failures, given_back.crashes) == ("queued", 0, 0)
    assert given_back.progress["rows_read"] > 0  # as far as it got, shown while it waits
    assert any(".resume-" in name for name in files_of(given_back))  # its point, kept
    assert (held is not None) == (way != "stopping")
    if way == "dropped" and held is not None:
        held.drop()
        held = None
    served = run_queue(sessions, turns, first=held)
    assert served[0] == b.name  # B's turn came first

    done = job_row(read, a_job)
    assert (done.status, done.failures, done.crashes) == ("succeeded", 0, 0)
    assert done.attempts >= 2
    assert_counted_once(database_url, a, expected)
    trips = sum(n_trips for _, n_trips in expected.values())
    timings = ("read_s", "apply_s")
    assert {k: v for k, v in done.progress.items() if k not in timings} == {
        "bytes_read": len(body),
        "rows_read": body.count(b"\n") - 1,
        "trips_seen": trips,
        "trips_failed": 0,
        "trips_applied": trips,
        "trips_duplicate": 0,
        "vehicles_done": len(expected),
        "errors": 1,
    }
    assert done.errors == [{"line": bad_line, "reason": "vehicle_id and trip_id are required"}]
    assert files_of(done) == []
    assert job_row(read, b_job).status == "succeeded"


def test_a_job_alone_is_never_given_back(
    client: TestClient, sessions: Sessions, turns: Settings, database_url: str
) -> None:
    read, write = sessions
    a = new_tenant(database_url)
    body, expected = fleet_log(parts=1)
    job_id = upload(client, a, body)
    fail_other_jobs(write, job_id)
    claim = claim_job(read, write, turns)
    assert claim is not None
    assert process_job(write, claim, turns) is None
    done = job_row(read, job_id)
    assert (done.status, done.attempts) == ("succeeded", 1)
    assert_counted_once(database_url, a, expected)


def test_two_tenants_long_jobs_take_turns_and_both_finish(
    client: TestClient, sessions: Sessions, turns: Settings, database_url: str
) -> None:
    """Neither starves: they alternate, turn after turn, until each has finished. Each job is
    long enough for three or four turns of a save's interval: with two, a first turn slowed
    by the process's first batch (its lazy imports) let the other job finish in one turn."""
    read, write = sessions
    a, b = new_tenant(database_url), new_tenant(database_url)
    body, expected = fleet_log(parts=3)
    jobs = [upload(client, a, body), upload(client, b, body)]
    fail_other_jobs(write, *jobs)
    served = run_queue(sessions, turns.model_copy(update={"batch_trip_memory_mb": 16.0}))
    assert served[:4] == [a.name, b.name, a.name, b.name], served
    for who, job_id in zip((a, b), jobs, strict=True):
        done = job_row(read, job_id)
        assert (done.status, done.failures, done.crashes) == ("succeeded", 0, 0)
        assert done.attempts >= 2
        assert_counted_once(database_url, who, expected)


def huge_gzip_log(members: int) -> bytes:
    """A gzip CSV of `members` x 1,000,000 rows made in milliseconds: one gzip member
    repeated (a file may hold several, read as one stream), 19.5 KB each. Its one trip fails
    at its second row (its time stands still), so its other rows are read and dropped: about
    3 million rows a second here, so 200 members take over a minute."""
    member = gzip.compress(b"v,t,0,2.5\n" * 1_000_000)
    return gzip.compress(b"vehicle_id,trip_id,t_s,ttc_s\n") + member * members


def test_another_tenants_small_job_ends_within_10_s_while_a_huge_job_runs(
    database_url: str, client: TestClient, tmp_path: Path
) -> None:
    """The decision's test, in a real service with the default settings: tenant A's job of
    200 million rows (4 MB of gzip, over a minute alone) holds the worker when tenant B
    uploads three rows; B's job ends within 10 s, A's still unfinished. Before, B waited for
    all of A's."""
    service = ServiceProcess(database_url, tmp_path / "spool")
    service.start()
    a, b = new_tenant(database_url), new_tenant(database_url)
    huge = huge_gzip_log(members=200)
    try:
        a_job = httpx.post(
            service.url + "/v1/batches",
            content=huge,
            headers={**a.headers, "Content-Type": "text/csv", "Content-Encoding": "gzip"},
            timeout=60,
        ).json()["job_id"]
        deadline = time.monotonic() + 60
        while read_job(service.url, a, a_job)["progress"]["rows_read"] == 0:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        posted = time.monotonic()
        b_job = httpx.post(
            service.url + "/v1/batches",
            content=b"vehicle_id,trip_id,t_s,ttc_s\nv,t,0,2.5\nv,t,0.1,2.4\nv,t,0.2,2.3\n",
            headers={**b.headers, "Content-Type": "text/csv"},
            timeout=60,
        ).json()["job_id"]
        done = wait_done(service.url, b, b_job, timeout_s=10)
        took = time.monotonic() - posted
        assert done["status"] == "succeeded", done
        assert read_job(service.url, a, a_job)["status"] in ("queued", "running")
        assert took < 10.0
    finally:
        service.kill()
        _fail_jobs_of(database_url, a)


def _fail_jobs_of(database_url: str, tenant: TenantKey) -> None:
    """Leave none of the tenant's jobs for a later test's worker to run."""
    engine = make_engine(database_url)
    try:
        with engine.begin() as connection:
            mine = select(Tenant.id).where(Tenant.name == tenant.name).scalar_subquery()
            connection.execute(
                update(BatchJob)
                .where(BatchJob.tenant_id == mine, BatchJob.status.in_(("queued", "running")))
                .values(status="failed")
            )
    finally:
        engine.dispose()
