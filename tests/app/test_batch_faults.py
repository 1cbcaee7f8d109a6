"""Batch jobs under the faults production brings: SIGKILL anywhere, SIGTERM, a database outage,
a full disk. Each ends as an uninterrupted run would: every job succeeds, each vehicle's
counts are those of the trips alone, no trip is counted twice, no file is left behind, and
none of it uses up a job's attempts (`failures` stays 0).

Seeded and bounded in time; they run in the suite (marker `faults`, to pick them out).
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import threading
import time
from collections import Counter
from collections.abc import Iterator
from datetime import timedelta
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db.base import utc_now
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import BatchJob, Tenant, Trip, Vehicle
from app.main import create_app
from app.services import job_queue
from app.services.batches import process_job
from app.services.job_queue import Claim, claim_job
from models import Telemetry, TransitionCounts, count_trip
from tests.app.conftest import TenantKey, new_tenant
from tests.app.service_process import KILL_MARK, ServiceProcess
from tests.app.test_batches import as_csv, log_rows
from tests.app.trips import SPACE, simulated_trips

pytestmark = pytest.mark.faults

#: Small chunks and room for two open trips (the others go to the scratch file), so that a job
#: takes long enough to be caught anywhere; a one-second lease (a heartbeat every 0.25 s).
SLOW_JOBS = {
    "batch_chunk_rows": "500",
    "batch_trip_memory_mb": "0.01",
    "batch_lease_s": "1",
    "batch_poll_s": "0.05",
}
KILLS = 20
#: How long a restarted service may take to resume a job whose lease has run out or that was
#: given back: a guard against a job left waiting, not a speed check (a lease not honoured
#: leaves it waiting for ever), so far above the seconds a loaded machine takes.
RESUMED_WITHIN_S = 120.0


Expected = dict[str, tuple[list[list[int]], int]]
"""Each vehicle's counts and number of trips, as its trips alone give them."""


def _expected(trips: dict[tuple[str, str], TransitionCounts]) -> Expected:
    vehicles = {vehicle for vehicle, _ in trips}
    return {
        vehicle: (
            TransitionCounts.total([c for (v, _), c in trips.items() if v == vehicle])
            .matrix.astype(int)
            .tolist(),
            sum(v == vehicle for v, _ in trips),
        )
        for vehicle in vehicles
    }


def fleet_log(parts: int = 5) -> tuple[bytes, Expected]:
    """A CSV log of 2 x `parts` vehicles' interleaved trips (three each): mostly reading."""
    rows: list[dict[str, Any]] = []
    trips: dict[tuple[str, str], TransitionCounts] = {}
    for seed in range(parts):
        more_rows, more = log_rows(seed=200 + 10 * seed)
        rows += [dict(r, vehicle_id=f"{r['vehicle_id']}-{seed}") for r in more_rows]
        trips.update({(f"{v}-{seed}", t): c for (v, t), c in more.items()})
    return as_csv(rows), _expected(trips)


def many_vehicles_log() -> tuple[bytes, Expected]:
    """A CSV log of 120 vehicles' short trips: mostly applying (a transaction a vehicle)."""
    rows: list[dict[str, Any]] = []
    trips: dict[tuple[str, str], TransitionCounts] = {}
    for number, body in enumerate(simulated_trips(120, seed=907, p3=0.05)):
        vehicle, frames = f"fleet-{number}", body["frames"]
        ttc = np.array([np.nan if v is None else v for v in frames["ttc_s"]])
        trips[(vehicle, body["trip_id"])] = count_trip(
            Telemetry.from_columns(frames["t_s"], ttc_s=ttc), SPACE
        ).counts
        rows += [
            {"vehicle_id": vehicle, "trip_id": body["trip_id"], "t_s": t, "ttc_s": v}
            for t, v in zip(frames["t_s"], frames["ttc_s"], strict=True)
        ]
    return as_csv(rows), _expected(trips)


def post_log(url: str, tenant: TenantKey, body: Any, key: str) -> httpx.Response:
    return httpx.post(
        url + "/v1/batches",
        content=body,
        headers={**tenant.headers, "Content-Type": "text/csv", "Idempotency-Key": key},
        timeout=60,
    )


def read_job(url: str, tenant: TenantKey, job_id: str) -> dict[str, Any]:
    job: dict[str, Any] = httpx.get(
        f"{url}/v1/batches/{job_id}", headers=tenant.headers, timeout=30
    ).json()
    return job


def wait_done(url: str, tenant: TenantKey, job_id: str, timeout_s: float = 120) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = read_job(url, tenant, job_id)
        if job["status"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish: {job}")


def assert_counted_once(database_url: str, tenant: TenantKey, expected: Expected) -> None:
    """The tenant's vehicles hold exactly their trips' counts, and each trip is recorded once
    (read from the database: one query, whatever the number of vehicles)."""
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            trips = (
                select(func.count(Trip.id)).where(Trip.vehicle_pk == Vehicle.id).scalar_subquery()
            )
            rows = connection.execute(
                select(Vehicle.vehicle_id, Vehicle.counts, trips)
                .join(Tenant, Tenant.id == Vehicle.tenant_id)
                .where(Tenant.name == tenant.name)
            ).all()
    finally:
        engine.dispose()
    found = {v: (counts["matrix"], counts["n_trips"], trips) for v, counts, trips in rows}
    assert found == {
        vehicle: (counts, n_trips, n_trips) for vehicle, (counts, n_trips) in expected.items()
    }, tenant.name


def fail_other_jobs(write: sessionmaker[Session], *job_ids: str) -> None:
    """Mark every other unfinished job failed, so that none of earlier tests is in the way of
    `job_ids` being claimed."""
    with write.begin() as session:
        session.execute(
            update(BatchJob)
            .where(BatchJob.job_id.not_in(job_ids), BatchJob.status.in_(("queued", "running")))
            .values(status="failed")
        )


def leftovers(batch_dir: Path) -> list[str]:
    return sorted(path.name for path in batch_dir.iterdir()) if batch_dir.exists() else []


def phase_at_kill(database_url: str, tenant_name: str) -> str:
    """Where the tenant's job was when the service died, by what the database holds."""
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            job = connection.execute(
                select(BatchJob.status, BatchJob.progress)
                .join(Tenant, Tenant.id == BatchJob.tenant_id)
                .where(Tenant.name == tenant_name)
            ).first()
    finally:
        engine.dispose()
    if job is None:
        return "upload"
    status: str = job[0]
    progress: dict[str, int] = job[1]
    if status == "running":
        return "apply" if progress["vehicles_done"] or progress["trips_applied"] else "read"
    return status


def slow_body(
    body: bytes, seconds: float = 0.5, pieces: int = 50, sending: threading.Event | None = None
) -> Iterator[bytes]:
    """The body, sent in `pieces` over about `seconds`; `sending` is set once the first is."""
    size = -(-len(body) // pieces)
    for start in range(0, len(body), size):
        time.sleep(seconds / pieces)
        yield body[start : start + size]
        if sending is not None:
            sending.set()


@pytest.mark.long
def test_killed_at_random_points_every_job_ends_as_an_uninterrupted_run(
    database_url: str, client: TestClient, tmp_path: Path
) -> None:
    """Twenty SIGKILLs, each placed by the job's own progress at a seeded point: a quarter
    halfway through sending the upload (the body then waits for the kill), the others once the
    job's saved progress has reached a seeded share (10% to 60%) of the rows it reads or of the
    vehicles it applies, on a log that is mostly read or one that is mostly applied. After each
    the service is started again and the client retries its upload with its key."""
    rng = random.Random(20261215)
    logs = {"read": fleet_log(), "apply": many_vehicles_log()}
    service = ServiceProcess(database_url, tmp_path / "spool", **SLOW_JOBS)
    service.start()
    try:
        phases: Counter[str] = Counter()
        resumed_after_s: list[float] = []
        for point in range(KILLS):
            tenant, key = new_tenant(database_url), f"fault-{point}"
            kind = "read" if point % 2 else "apply"
            body, expected = logs[kind]
            if point % 4 == 1:  # mid-upload: the client's request dies with the service
                halfway, killed = threading.Event(), threading.Event()
                uploader = threading.Thread(
                    target=_upload_ignoring_errors,
                    args=(service.url, tenant, _body_held_halfway(body, halfway, killed), key),
                )
                uploader.start()
                assert halfway.wait(timeout=60)
                service.kill()
                killed.set()
                uploader.join()
            else:
                posted = post_log(service.url, tenant, body, key)
                assert posted.status_code == 202, posted.text
                # Into the phase this log is heavy in, to a seeded share of it by the progress
                # saved (four times a second), so that the kill lands inside that phase.
                share = rng.uniform(0.1, 0.6)
                if kind == "read":
                    target = ("rows_read", max(1, int(share * (body.count(b"\n") - 1))))
                else:
                    target = ("vehicles_done", max(1, int(share * len(expected))))
                _wait_for_progress(service.url, tenant, posted.json()["job_id"], *target)
                service.kill()
            phases[phase_at_kill(database_url, tenant.name)] += 1
            back_at = service.start()
            # The client retries with the same key: the job it made, or a new one if none was.
            retried = post_log(service.url, tenant, body, key)
            assert retried.status_code in (200, 202), retried.text
            job_id = retried.json()["job_id"]
            attempts = retried.json()["attempts"]
            while (seen := read_job(service.url, tenant, job_id))["status"] == "running" and (
                seen["attempts"] == attempts
            ):
                # The dead worker's 1 s lease running out: 0.1 to 2.5 s on a quiet machine,
                # up to 31 s seen with other suites loading both cores.
                assert time.monotonic() - back_at < RESUMED_WITHIN_S, (point, seen)
                time.sleep(0.02)
            resumed_after_s.append(time.monotonic() - back_at)
            done = wait_done(service.url, tenant, job_id)
            assert (done["status"], done["failures"], done["crashes"]) == ("succeeded", 0, 0), (
                point,
                done,
            )
            assert_counted_once(database_url, tenant, expected)
        assert leftovers(service.batch_dir) == []
    finally:
        service.kill()
    print("resumed after (s):", sorted(round(seconds, 1) for seconds in resumed_after_s))
    # Where the kills fell, by the progress the database held: where they were placed.
    assert phases == {"upload": 5, "read": 5, "apply": 10}, phases


def _body_held_halfway(body: bytes, halfway: threading.Event, killed: threading.Event) -> Any:
    """The body in pieces; after half of them it says so and waits until the service is
    killed, so that the upload cannot end first."""
    pieces = [body[start : start + 4096] for start in range(0, len(body), 4096)]
    for number, piece in enumerate(pieces):
        if number == len(pieces) // 2:
            halfway.set()
            killed.wait(timeout=60)
        yield piece


def _wait_for_progress(url: str, tenant: TenantKey, job_id: str, name: str, at_least: int) -> None:
    """Until the job's saved progress has `name` at `at_least` or more (it must not end
    first: that would be a kill that cannot land)."""
    deadline = time.monotonic() + 120
    while (seen := read_job(url, tenant, job_id))["progress"][name] < at_least:
        assert seen["status"] in ("queued", "running"), seen
        assert time.monotonic() < deadline, seen
        time.sleep(0.01)


def _upload_ignoring_errors(url: str, tenant: TenantKey, body: Any, key: str) -> None:
    with contextlib.suppress(httpx.HTTPError):  # the service died under it
        post_log(url, tenant, body, key)


def test_sigterm_lets_requests_finish_and_gives_the_job_back_at_once(
    database_url: str, client: TestClient, tmp_path: Path
) -> None:
    """A lease longer than the test may wait (600 s), so that only a job given back is
    resumed, and a job that outlasts the request in flight (about 3 s against 0.6 s)."""
    body, expected = fleet_log(parts=12)
    service = ServiceProcess(
        database_url, tmp_path / "spool", **{**SLOW_JOBS, "batch_lease_s": "600"}
    )
    service.start()
    tenant, other = new_tenant(database_url), new_tenant(database_url)
    try:
        job = post_log(service.url, tenant, body, "sigterm").json()
        while read_job(service.url, tenant, job["job_id"])["status"] != "running":
            time.sleep(0.01)
        # A request in flight when the signal comes: a slow upload, still sending (once it
        # has begun: a loaded machine may take longer than a fixed pause to connect).
        answers: list[httpx.Response] = []
        sending = threading.Event()
        uploader = threading.Thread(
            target=lambda: answers.append(
                post_log(
                    service.url, other, slow_body(body, seconds=0.6, sending=sending), "in-flight"
                )
            )
        )
        uploader.start()
        assert sending.wait(timeout=30)
        time.sleep(0.1)
        assert service.process is not None
        stopping = service.process
        stopping.terminate()
        uploader.join(timeout=60)
        stopping.wait(timeout=60)
        service.process = None
        assert [answer.status_code for answer in answers] == [202]
        engine = make_engine(database_url)
        try:
            with engine.connect() as connection:
                status, lease = connection.execute(
                    select(BatchJob.status, BatchJob.lease_until).where(
                        BatchJob.job_id == job["job_id"]
                    )
                ).one()
        finally:
            engine.dispose()
        assert (status, lease) == ("queued", None)
        back_at = service.start()
        while read_job(service.url, tenant, job["job_id"])["attempts"] < 2:
            # Resumed: given back, since its lease has far from run out.
            assert time.monotonic() - back_at < RESUMED_WITHIN_S
            time.sleep(0.02)
        for who, job_id in ((tenant, job["job_id"]), (other, answers[0].json()["job_id"])):
            done = wait_done(service.url, who, job_id)
            assert (done["status"], done["failures"]) == ("succeeded", 0), done
            assert_counted_once(database_url, who, expected)
        assert leftovers(service.batch_dir) == []
    finally:
        service.kill()


def test_a_database_outage_mid_job_does_not_fail_it(
    postgres_url: str,
    tmp_path: Path,
) -> None:
    """PostgreSQL: the job's database refuses connections and drops those it had, for a
    second, while the job is being read; the job is given back, run again, and succeeds with
    the same counts, its attempts untouched."""
    import psycopg

    from tests.app.conftest import PG_ADMIN_URL

    body, expected = fleet_log()
    service = ServiceProcess(postgres_url, tmp_path / "spool", **SLOW_JOBS)
    service.start()
    tenant = new_tenant(postgres_url)
    name = postgres_url.rsplit("/", 1)[1]
    try:
        job = post_log(service.url, tenant, body, "outage").json()
        while read_job(service.url, tenant, job["job_id"])["progress"]["rows_read"] == 0:
            time.sleep(0.01)
        with psycopg.connect(PG_ADMIN_URL, autocommit=True) as admin:
            admin.execute(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS false')
            admin.execute(
                "SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = %s",
                (name,),
            )
            time.sleep(1.0)
            admin.execute(f'ALTER DATABASE "{name}" ALLOW_CONNECTIONS true')
        done = wait_done(service.url, tenant, job["job_id"])
        assert (done["status"], done["failures"]) == ("succeeded", 0), done
        assert done["attempts"] >= 2  # it was given back and run again
        assert_counted_once(postgres_url, tenant, expected)
        assert leftovers(service.batch_dir) == []
    finally:
        service.kill()


@pytest.fixture
def full_disk(tmp_path: Path) -> Iterator[Path]:
    """A 1 MiB tmpfs: a batch directory that fills up."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    made = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)],
        capture_output=True,
        text=True,
        check=False,
    )
    if made.returncode != 0:
        reason = f"cannot mount a tmpfs here: {made.stderr.strip()}"
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


def test_a_full_disk_during_an_upload_is_a_507_and_stores_nothing(
    settings: Settings, client: TestClient, database_url: str, full_disk: Path
) -> None:
    tenant = new_tenant(database_url)
    with TestClient(
        create_app(settings.model_copy(update={"batch_dir": str(full_disk)})),
        raise_server_exceptions=False,
    ) as small:
        response = small.post(
            "/v1/batches",
            content=os.urandom(3 << 20),
            headers={**tenant.headers, "Content-Type": "text/csv", "Idempotency-Key": "full"},
        )
        assert response.status_code == 507, response.text
        assert response.headers["content-type"] == "application/problem+json"
        assert response.json()["type"].endswith("/insufficient-storage")
        assert list(full_disk.iterdir()) == []
        # Once there is room, the same key makes a job: the refused upload left none behind.
        retried = small.post(
            "/v1/batches",
            content=b"vehicle_id,trip_id,t_s\n",
            headers={**tenant.headers, "Content-Type": "text/csv", "Idempotency-Key": "full"},
        )
        assert retried.status_code == 202, retried.text
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            jobs = connection.scalar(
                select(func.count())
                .select_from(BatchJob)
                .join(Tenant, Tenant.id == BatchJob.tenant_id)
                .where(Tenant.name == tenant.name)
            )
    finally:
        engine.dispose()
    assert jobs == 1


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
        fail_other_jobs(write, job_id)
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


# One database: three starts of the service cost about 4 s of CPU each. How a claim counts
# crashes is tested on both, in process, by the next test.
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_a_file_that_kills_its_worker_each_time_is_failed_after_batch_max_crashes(
    database_url: str, client: TestClient, tmp_path: Path
) -> None:
    """A job whose file kills the process reading it (SIGKILL before any progress, as the
    20,000-deep NDJSON line did by crashing pyarrow) is taken over after each restart until
    `batch_max_crashes` (2 here) attempts in a row have died no further than the one before;
    then it is failed with the reason, its file deleted, and another tenant's job runs. The
    job is followed in the database: the service may die before it answers."""
    service = ServiceProcess(
        database_url,
        tmp_path / "spool",
        asgi_app="tests.app.crashing_service:app",
        **{**SLOW_JOBS, "batch_max_crashes": "2"},
    )
    crasher, other = new_tenant(database_url), new_tenant(database_url)
    rows, _ = log_rows(seed=401)
    body = as_csv([{**rows[0], "vehicle_id": KILL_MARK.decode()}, *rows[1:]])
    service.start()
    try:
        with contextlib.suppress(httpx.HTTPError):  # the worker may kill it before the 202
            post_log(service.url, crasher, body, "crash-loop")
        deaths = 0
        while True:  # each death is followed by a restart, as a supervisor would
            assert service.wait_exit(timeout_s=60) == -signal.SIGKILL
            deaths += 1
            assert deaths <= 2, "the job was run again after batch_max_crashes crashes"
            service.launch()
            if _ended_while_alive(service, database_url, crasher):
                break
        service.wait_up()
        failed = read_job(service.url, crasher, _job_of(database_url, crasher)[0])
        assert (failed["status"], failed["attempts"], failed["crashes"]) == ("failed", 2, 2)
        assert failed["failures"] == 0
        assert "2 attempts ended with no recorded outcome" in failed["errors"][-1]["reason"]
        assert leftovers(service.batch_dir) == []
        good, expected = fleet_log(parts=1)
        done = wait_done(
            service.url, other, post_log(service.url, other, good, "after").json()["job_id"]
        )
        assert (done["status"], done["crashes"]) == ("succeeded", 0), done
        assert_counted_once(database_url, other, expected)
    finally:
        service.kill()


def _job_of(database_url: str, tenant: TenantKey) -> tuple[str, str]:
    """The tenant's one job: its id and status, read from the database."""
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            job_id, status = connection.execute(
                select(BatchJob.job_id, BatchJob.status)
                .join(Tenant, Tenant.id == BatchJob.tenant_id)
                .where(Tenant.name == tenant.name)
            ).one()
    finally:
        engine.dispose()
    return job_id, status


def _ended_while_alive(service: ServiceProcess, database_url: str, tenant: TenantKey) -> bool:
    """Whether the tenant's job ended while the service lived (False: the service died)."""
    while service.running():
        if _job_of(database_url, tenant)[1] not in ("queued", "running"):
            return True
        time.sleep(0.05)
    return False


def test_a_crash_counts_only_when_the_attempt_got_no_further_than_the_one_before(
    database_url: str, client: TestClient, settings: Settings
) -> None:
    """Attempts whose lease ran out with the progress they saved: the count of crashes grows
    while they get no further than the furthest crash before, starts again when one gets
    further, is left alone by a job given back, and at batch_max_crashes (2) fails the job
    and deletes its file instead of claiming it."""
    tenant = new_tenant(database_url)
    rows, _ = log_rows(seed=402)
    job_id = client.post(
        "/v1/batches", content=as_csv(rows), headers={**tenant.headers, "Content-Type": "text/csv"}
    ).json()["job_id"]
    bounded = settings.model_copy(update={"batch_max_crashes": 2})
    engine = make_engine(database_url)
    try:
        read, write = make_session_factory(engine), make_session_factory(make_write_engine(engine))
        fail_other_jobs(write, job_id)

        def die_after(claim: Claim | None, rows_read: int) -> None:
            """The attempt saved this progress, then its process died (its lease runs out)."""
            assert claim is not None
            with write.begin() as session:
                job = session.get_one(BatchJob, claim.job_pk)
                job.progress = {**job.progress, "rows_read": rows_read}
                job.lease_until = utc_now() - timedelta(seconds=1)

        def crashes() -> tuple[str, int, int]:
            with read.begin() as session:
                job = session.scalars(select(BatchJob).where(BatchJob.job_id == job_id)).one()
                return job.status, job.crashes, job.crash_mark

        claim = claim_job(read, write, bounded)
        die_after(claim, 0)
        claim = claim_job(read, write, bounded)
        assert crashes() == ("running", 1, 0)  # no further than nothing: one
        die_after(claim, 30)
        claim = claim_job(read, write, bounded)
        assert crashes() == ("running", 0, 30)  # further: the count starts again
        die_after(claim, 20)
        claim = claim_job(read, write, bounded)
        assert crashes() == ("running", 1, 30)
        assert claim is not None
        job_queue.release(write, claim)  # given back (a shutdown): not a crash
        claim = claim_job(read, write, bounded)
        assert crashes() == ("running", 1, 30)
        with read.begin() as session:
            upload = Path(
                session.scalars(select(BatchJob.path).where(BatchJob.job_id == job_id)).one()
            )
        assert upload.exists()
        die_after(claim, 30)
        assert claim_job(read, write, bounded) is None  # failed, and no other job waits
        assert crashes() == ("failed", 2, 30)
        assert not upload.exists()
    finally:
        engine.dispose()
