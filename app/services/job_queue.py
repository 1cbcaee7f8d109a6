"""The batch job queue: a job per stored upload, claimed by one worker at a time under a lease.

A worker claims a queued job, the oldest of the tenant served least recently (so tenants take
turns, and a job gives its job back at a save while another tenant's waits: `services.batches`),
or a running one whose lease ran out because its worker died. A tenant's queue is bounded in
uploads and bytes (`upload_room`). While it runs the job a `Heartbeat` thread renews the
lease every quarter of `batch_lease_s`, so a job whose worker was killed is taken over within
`batch_lease_s` (four heartbeats), not after the longest a job may take. The price: the
heartbeat speaks for the process, not for the job's progress, so a job whose thread hung (it
never has, but a deadlock would) keeps its lease while its process lives; the service's log
and the job's progress, which then stands still, tell. `attempts` counts the starts and fences the
writes: a worker writes to its job only while the job is still running as its attempt
(`owned`), so a worker that stalled past its lease stops at its next write.

Only a failure of the job's own work counts against it: `record_failure` adds one to
`failures` and requeues the job, or fails it at `batch_max_attempts`. A database outage and a
shutdown are not the job's failures: a stopping or disconnected worker gives its job back
(`release`), and the job runs again with its budget untouched.

A killed worker loses its lease, and its attempt ends with no recorded outcome. That is a
crash, and it is not the job's failure either (the machine was restarted, say), unless it
repeats: a file that kills its worker each time (by exhausting memory, by a crash in a library
reading it) would otherwise keep every restarted worker in a crash loop. So when `claim_job`
takes over a job whose lease ran out, it compares how far the dead attempt got
(`progress_mark`, from its last saved progress) with the furthest any earlier crashed attempt
got (`crash_mark`): no further, and it is one more of `crashes`; further, and the count starts
again. At `batch_max_crashes` the job is failed with the reason, and the claim goes on to the
next job. A job given back is queued, not running, so a shutdown or an outage the worker lived
through never counts (the worker gives its job back once the database answers again). What can
still look like a crash is an outage longer than a lease in which another process takes the job
over before its owner gives it back: it counts only if that attempt had got no further than an
earlier crash, and only `batch_max_crashes` of them in a row fail the job.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from types import TracebackType
from typing import Any

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import batch_jobs
from app.db.base import utc_now
from app.db.tables import TRIP_LOG, BatchJob
from app.errors import (
    ConflictError,
    FieldIssue,
    InvalidInputError,
    NotFoundError,
    QueueFullError,
)
from app.schemas.batches import BatchJobOut
from app.services.resource_ids import id_pattern, new_id
from app.services.tenants import TenantRef
from app.services.uploads import StoredUpload, delete_job_files

log = logging.getLogger("riskpricing.batches")

#: The error report keeps this many entries; `errors` in the progress counts them all.
MAX_REPORTED_ERRORS = 1000


def job_out(job: BatchJob) -> BatchJobOut:
    return BatchJobOut(
        job_id=job.job_id,
        status=job.status,
        file_format=job.file_format,
        compressed=job.compressed,
        strict=job.strict,
        size_bytes=job.size_bytes,
        content_sha256=job.content_sha256,
        attempts=job.attempts,
        failures=job.failures,
        crashes=job.crashes,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
        progress=job.progress,
        errors=job.errors,
    )


def empty_progress() -> dict[str, Any]:
    return {
        "bytes_read": 0,
        "rows_read": 0,
        "trips_seen": 0,
        "trips_failed": 0,
        "trips_applied": 0,
        "trips_duplicate": 0,
        "vehicles_done": 0,
        "errors": 0,
        "read_s": 0.0,
        "apply_s": 0.0,
    }


@dataclass
class JobRun:
    """What an attempt at a job has seen so far: its progress and error report, and the last
    trip it applied (vehicle_id, trip_id), once it applies."""

    progress: dict[str, Any] = field(default_factory=empty_progress)
    errors: list[dict[str, Any]] = field(default_factory=list)
    applied_through: tuple[str, str] | None = None

    def error(self, **entry: Any) -> None:
        self.progress["errors"] += 1
        if len(self.errors) < MAX_REPORTED_ERRORS:
            self.errors.append(entry)


#: What a job id is: "b_" and 32 lowercase hex digits, as `create_job` issues them. A path
#: segment of another shape is a 422 naming it (an unknown one of this shape is a 404).
JOB_ID_PATTERN = id_pattern("b_")


def upload_room(
    session: Session, tenant: TenantRef, settings: Settings, idempotency_key: str | None
) -> int | None:
    """How many bytes an upload of the tenant may bring before its body is read: what its
    queue has room for (a QueueFullError if that is no more upload, or no byte). None: the
    Idempotency-Key names a job already, which the upload returns."""
    if idempotency_key is not None and batch_jobs.get_job_by_idempotency_key(
        session, tenant.id, idempotency_key
    ):
        return None
    count, size = batch_jobs.queued_uploads(session, tenant.id)
    if count >= settings.batch_max_queued_uploads:
        limit = settings.batch_max_queued_uploads
        raise QueueFullError(
            "queued_uploads",
            limit,
            f"this tenant has {count:,} uploads queued or running, the most it may have "
            "(RISKPRICING_BATCH_MAX_QUEUED_UPLOADS): retry once some of its jobs have finished",
        )
    room = settings.batch_max_queued_bytes - size
    if room <= 0:
        raise queue_full_of_bytes(settings)
    return room


def queue_full_of_bytes(settings: Settings) -> QueueFullError:
    """The refusal of an upload that would take its tenant's queue over its bytes."""
    limit = settings.batch_max_queued_bytes
    return QueueFullError(
        "queued_bytes",
        limit,
        f"this tenant's queued and running uploads would hold more than {limit:,} bytes "
        "(RISKPRICING_BATCH_MAX_QUEUED_BYTES): retry once some of its jobs have finished",
    )


def create_job(
    session: Session,
    tenant: TenantRef,
    upload: StoredUpload,
    settings: Settings,
    *,
    file_format: str,
    compressed: bool,
    strict: bool,
    idempotency_key: str | None,
) -> tuple[BatchJobOut, bool]:
    """The job of a stored upload; with a known Idempotency-Key, the existing job instead.

    Returns the job and whether it is new. The same key with another file is a 422. A new
    job is admitted against its tenant's queue limits again, the tenant's uploads one at a
    time (`upload_room` looked before the body came, and others may have been queued since);
    refused, its upload is deleted.
    """
    if idempotency_key is not None:
        existing = batch_jobs.get_job_by_idempotency_key(session, tenant.id, idempotency_key)
        if existing is not None:
            upload.path.unlink(missing_ok=True)
            if existing.content_sha256 != upload.content_sha256:
                raise InvalidInputError(
                    "Idempotency-Key was used before with a different upload",
                    [FieldIssue("Idempotency-Key", "reused with a different upload")],
                )
            return job_out(existing), False
    batch_jobs.lock_tenant_queue(session, tenant.id)
    try:
        room = upload_room(session, tenant, settings, None)
        if room is not None and upload.size_bytes > room:
            raise queue_full_of_bytes(settings)
    except QueueFullError:
        upload.path.unlink(missing_ok=True)
        raise
    job = BatchJob(
        job_id=new_id("b_"),
        tenant_id=tenant.id,
        idempotency_key=idempotency_key,
        status="queued",
        file_format=file_format,
        compressed=compressed,
        strict=strict,
        path=str(upload.path),
        size_bytes=upload.size_bytes,
        content_sha256=upload.content_sha256,
        attempts=0,
        failures=0,
        progress=empty_progress(),
        errors=[],
    )
    session.add(job)
    try:
        session.flush()
    except IntegrityError as exc:  # the same key, in a request that got there first
        upload.path.unlink(missing_ok=True)
        raise ConflictError(
            "an upload with this Idempotency-Key is being queued; retry it",
            [FieldIssue("Idempotency-Key", "in use by a concurrent request")],
        ) from exc
    return job_out(job), True


def read_job(session: Session, tenant: TenantRef, job_id: str) -> BatchJobOut:
    """A job of this tenant."""
    job = batch_jobs.get_job(session, tenant.id, job_id)
    if job is None:
        raise NotFoundError(f"batch job {job_id!r} not found")
    return job_out(job)


@dataclass(frozen=True)
class Claim:
    """A job leased by `claim_job`: its primary key, which attempt this is, and its kind."""

    job_pk: int
    attempt: int
    kind: str = TRIP_LOG


class SupersededError(Exception):
    """The job is no longer this attempt's: its lease ran out and another worker took it."""


def claim_job(
    read_sessions: sessionmaker[Session], sessions: sessionmaker[Session], settings: Settings
) -> Claim | None:
    """Lease a queued job (or one whose worker's lease ran out): the oldest of the tenant
    served least recently (`batch_jobs.lock_claimable`). A plain read looks first, so an idle
    worker never takes SQLite's write lock. A job taken over from a dead worker that has
    crashed `batch_max_crashes` times is failed instead (its files are deleted once that is
    committed), and the next job is looked at. The job's progress is the last attempt's until
    the new one saves its own (`services.batches`)."""
    with read_sessions.begin() as session:
        if not batch_jobs.any_claimable(session, utc_now()):
            return None
    given_up: list[Path] = []
    claim = None
    with sessions.begin() as session:
        now = utc_now()
        while (job := batch_jobs.lock_claimable(session, now)) is not None:
            if job.status == "running" and _crashed_too_often(job, settings):
                if job.upload is not None:
                    given_up.append(job.upload)
                session.flush()  # no longer claimable: the next one is looked at
                continue
            job.status = "running"
            job.attempts += 1
            job.lease_until = now + timedelta(seconds=settings.batch_lease_s)
            job.started_at = job.started_at or now
            batch_jobs.mark_claimed(session, job.tenant_id, now)
            claim = Claim(job.id, job.attempts, job.kind)
            break
    for path in given_up:
        delete_job_files(path)
    return claim


def progress_mark(progress: dict[str, Any]) -> int:
    """How far an attempt got, by its saved progress: rows read, then trips applied (or found
    recorded already, as they are when a job runs again). It only grows during an attempt."""
    names = ("rows_read", "trips_applied", "trips_duplicate")  # (a fleet prior's job: none)
    return sum(int(progress.get(name, 0)) for name in names)


def _crashed_too_often(job: BatchJob, settings: Settings) -> bool:
    """Count the crash of the job's last attempt (its lease ran out with no outcome recorded)
    if it got no further than an earlier one; at `batch_max_crashes`, fail the job."""
    mark = progress_mark(job.progress)
    if mark > job.crash_mark:  # further than any crash before: not a loop, the count restarts
        job.crash_mark, job.crashes = mark, 0
    else:
        job.crashes += 1
    if job.crashes < settings.batch_max_crashes:
        job.errors = [
            {
                "attempt": job.attempts,
                "reason": "ended with no recorded outcome (its process died); "
                f"{job.crashes} of {settings.batch_max_crashes} such attempts in a row with "
                "no further progress fail the job",
            }
        ]
        return False
    job.status = "failed"
    job.lease_until = None
    job.finished_at = utc_now()
    job.errors = [
        {
            "reason": f"the job's last {job.crashes} attempts ended with no recorded outcome "
            "(the process running it died: killed, out of memory, or a crash in a library "
            "reading the file), each getting no further than the one before: given up, so "
            "that the file cannot keep the workers in a crash loop. Trips applied before are "
            "kept"
        }
    ]
    return True


def retry_notes(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The entries of a report that say why an earlier attempt was retried (they carry its
    `attempt`): a new attempt's report starts with them."""
    return [entry for entry in errors if "attempt" in entry]


def owned(session: Session, claim: Claim) -> BatchJob:
    """The claimed job, locked, if it is still this attempt's; else SupersededError."""
    job = batch_jobs.lock_attempt(session, claim.job_pk, claim.attempt)
    if job is None:
        raise SupersededError(claim.job_pk)
    return job


def save_progress(sessions: sessionmaker[Session], claim: Claim, run: JobRun) -> bool:
    """Save the attempt's progress; whether another tenant's job is waiting meanwhile (the
    attempt then gives its job back, `services.batches`)."""
    with sessions.begin() as session:
        job = owned(session, claim)
        job.progress = dict(run.progress)
        job.errors = list(run.errors)
        return batch_jobs.others_waiting(session, job.tenant_id, utc_now())


def finish(sessions: sessionmaker[Session], claim: Claim, run: JobRun, *, failed: bool) -> None:
    """Record the attempt's outcome: the job succeeded, or failed for a fault of its file."""
    with sessions.begin() as session:
        end(owned(session, claim), run, failed=failed)


def end(job: BatchJob, run: JobRun, *, failed: bool) -> None:
    """Mark an owned job ended, in the caller's transaction, with its progress and report."""
    job.status = "failed" if failed else "succeeded"
    job.progress = run.progress
    job.errors = run.errors
    job.finished_at = utc_now()
    job.lease_until = None


def release(
    sessions: sessionmaker[Session],
    claim: Claim,
    *,
    after: timedelta | None = None,
    reason: str | None = None,
    run: JobRun | None = None,
) -> None:
    """Give the job back to the queue, its budget untouched (a shutdown, an outage, another
    tenant's turn): to be claimed again at once, or not before `after` from now; `reason` is
    kept in its report. `run`: the progress and report it resumes from (`job_resume`)."""
    with sessions.begin() as session:
        job = owned(session, claim)
        job.status = "queued"
        job.lease_until = None if after is None else utc_now() + after
        if run is not None:
            job.progress = dict(run.progress)
            job.errors = list(run.errors)
        if reason is not None:
            job.errors = [{"attempt": job.attempts, "reason": f"given back, to retry: {reason}"}]


def record_failure(
    sessions: sessionmaker[Session], claim: Claim, reason: str, settings: Settings
) -> Path | None:
    """Count a failure of the job's own work: the job is queued again, or failed once it has
    failed `batch_max_attempts` times. When it is failed, its upload's path (if it has one):
    its files go once that is committed (`uploads.delete_job_files`)."""
    with sessions.begin() as session:
        job = owned(session, claim)
        job.failures += 1
        job.lease_until = None
        if job.failures < settings.batch_max_attempts:
            job.status = "queued"
            job.errors = [{"attempt": job.attempts, "reason": f"failed, retried: {reason}"}]
            return None
        job.status = "failed"
        job.finished_at = utc_now()
        then = (
            "Nothing more is applied, trips applied before are kept: upload the file again "
            "to finish it"
            if job.upload is not None
            else "No prior was made"
        )
        job.errors = [
            {"reason": f"the job failed {job.failures} times; the last: {reason}. {then}"}
        ]
        return job.upload


class Heartbeat:
    """Renews a claim's lease every quarter of `batch_lease_s`, in a thread, while the job
    runs. A renewal that finds the job taken over sets `lost`; one that fails (the database
    is away) is tried again at the next beat, and the lease still has three beats to run."""

    def __init__(self, sessions: sessionmaker[Session], claim: Claim, settings: Settings) -> None:
        self._sessions = sessions
        self._claim = claim
        self._lease = timedelta(seconds=settings.batch_lease_s)
        self._every_s = settings.batch_lease_s / 4
        self._stop = threading.Event()
        self.lost = False
        self._thread = threading.Thread(target=self._beat, name="batch-heartbeat", daemon=True)

    def __enter__(self) -> Heartbeat:
        self._thread.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self._stop.set()
        # A beat stuck waiting for SQLite's write lock is not waited for past one beat: it is
        # a daemon, and a renewal landing after the job ended or was given back changes
        # nothing (it renews only a job still running as this attempt).
        self._thread.join(timeout=self._every_s)

    def _beat(self) -> None:
        while not self._stop.wait(self._every_s):
            try:
                with self._sessions.begin() as session:
                    until = utc_now() + self._lease
                    if not batch_jobs.renew_lease(
                        session, self._claim.job_pk, self._claim.attempt, until
                    ):
                        self.lost = True
                        return
            except Exception:
                log.warning("batch job %s: heartbeat failed", self._claim.job_pk, exc_info=True)
