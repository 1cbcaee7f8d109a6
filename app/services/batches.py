"""Batch jobs: one attempt at ingesting a stored trip log, and what ends it.

The parts, each in its module: an upload is stored durably (`services.uploads`) and queued
(`services.job_queue`); a worker (`app.worker`) claims it and calls `process_job` here, which
runs the counting pass (`services.batch_counting`, reading the file with `services.trip_logs`
into a scratch `services.trip_store`) and then the apply step (`services.batch_apply`).

An attempt ends in one of four ways:

- The job succeeded, or failed for a fault of its file (`BadFileError`: unreadable, not a trip
  log, a bad row in strict mode). The outcome is recorded and the upload deleted.
- It was superseded: its lease ran out and another worker took the job. It stops at its next
  write and leaves the job and its file to the new attempt.
- It was stopped (the service is shutting down), or met an error of its environment: any
  database error, or the machine's (the scratch disk full, an I/O error; `is_environmental`).
  The job is given back to the queue with its budget untouched (after a shutdown at once,
  else after a heartbeat's pause) and runs again from the start; the trips it applied already
  are skipped as recorded, so no trip is counted twice, and its file is kept.
- Any other error (a bug, say) is a failure of the job's own work: counted, and the job
  retried until it has failed `batch_max_attempts` times.

A job's end is committed first and its files are deleted after (`uploads.delete_job_files`),
never the other way round: a job still live whose upload was deleted could never run again.
So for a moment a job reads as ended while its files are still there; if the process dies in
that moment, the files belong to no live job and the sweep deletes them.
"""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import astuple
from datetime import timedelta
from pathlib import Path

from sqlalchemy import exc as sa_exc
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import repositories
from app.lazy_imports import freeze_new_modules, import_then_freeze
from app.services import job_queue
from app.services.batch_apply import APPLY_GROUP_TRIPS, apply_trips
from app.services.job_queue import Claim, Heartbeat, JobRun, SupersededError
from app.services.tenants import TenantRef, default_space
from app.services.trip_store import TripStore
from app.services.uploads import delete_job_files, delete_scratch, scratch_path

log = logging.getLogger("riskpricing.batches")


class StoppedError(Exception):
    """The service is stopping: the attempt gives its job back."""


#: The scratch file's SQLite errors that are its disk's, not the job's.
_SCRATCH_DISK_ERRORS = {"SQLITE_FULL", "SQLITE_IOERR", "SQLITE_CANTOPEN", "SQLITE_BUSY"}


def is_environmental(error: BaseException) -> bool:
    """Whether an error is the environment's rather than the job's: any database error (an
    outage, a busy SQLite file, a schema the code does not match: the operator's to fix, the
    job's only to wait for), or the machine failing it (the scratch file's disk full or
    failing, an I/O error, a missing or unopenable file: an OSError with an errno)."""
    if isinstance(error, sa_exc.SQLAlchemyError):
        return True
    if isinstance(error, sqlite3.Error):  # the scratch file (the database's come wrapped)
        name = getattr(error, "sqlite_errorname", "")
        return name in _SCRATCH_DISK_ERRORS or name.startswith("SQLITE_IOERR")
    return isinstance(error, OSError) and error.errno is not None


def process_job(
    sessions: sessionmaker[Session],
    claim: Claim,
    settings: Settings,
    stopping: threading.Event | None = None,
) -> None:
    """Run one attempt at a claimed job and record how it ended (in a worker thread; see the
    module docstring). `stopping`, once set, makes the attempt give its job back at its next
    save."""
    stopping = stopping or threading.Event()
    try:
        with Heartbeat(sessions, claim, settings) as heartbeat:

            def check() -> None:
                if heartbeat.lost:
                    raise SupersededError(claim.job_pk)
                if stopping.is_set():
                    raise StoppedError

            path = _process(sessions, claim, settings, check)
        delete_job_files(path)
    except SupersededError:
        log.warning("batch job %s: attempt %s was taken over; stopped", *astuple(claim))
    except StoppedError:
        log.info("batch job %s: the service is stopping; job given back", claim.job_pk)
        _give_back(sessions, claim, settings, stopping, reason=None)
    except Exception as error:
        reason = f"{type(error).__name__}: {error}"
        if is_environmental(error):
            log.warning("batch job %s: given back, to retry: %s", claim.job_pk, reason)
            _give_back(sessions, claim, settings, stopping, reason=reason)
            return
        log.exception("batch job %s: attempt %s failed", *astuple(claim))
        try:
            given_up = job_queue.record_failure(sessions, claim, reason, settings)
        except SupersededError:
            return
        if given_up is not None:
            delete_job_files(given_up)


def _give_back(
    sessions: sessionmaker[Session],
    claim: Claim,
    settings: Settings,
    stopping: threading.Event,
    *,
    reason: str | None,
) -> None:
    """Release the job: at once for a shutdown (`reason` None), else to be claimed again
    after a heartbeat's pause, so that a job whose error repeats waits its turn behind the
    others instead of taking the worker back at once. Retried for as long as the database is
    away (unless the service is stopping), so that an outage is not taken for a crash: a job
    whose lease ran out with no outcome recorded counts as one (`job_queue.claim_job`)."""
    not_before = None if reason is None else timedelta(seconds=settings.batch_lease_s / 4)
    pause = 0.05
    while True:
        try:
            job_queue.release(sessions, claim, after=not_before, reason=reason)
            return
        except SupersededError:
            return
        except Exception as error:
            if not is_environmental(error):
                log.warning("batch job %s: not given back; its lease will run out", claim.job_pk)
                return
        # Stopping: one try only, so that shutdown is not held up.
        if stopping.is_set():
            return
        time.sleep(pause)
        pause = min(2 * pause, 1.0)


def _process(
    sessions: sessionmaker[Session],
    claim: Claim,
    settings: Settings,
    check: Callable[[], None],
) -> Path:
    """Count the job's file, apply it and record the outcome; the upload's path."""
    # pyarrow, which reads the file, and pandas, which pyarrow imports at its first conversion:
    # imported by a process's first job, and frozen (app.lazy_imports)
    import_then_freeze("app.services.batch_counting", "pyarrow.pandas_compat")
    from app.services.batch_counting import count_file, trips_in_memory
    from app.services.trip_logs import BadFileError

    with sessions.begin() as session:
        job = job_queue.owned(session, claim)
        tenant = TenantRef.of(repositories.get_tenant(session, job.tenant_id))
        path, file_format, compressed, strict = (
            Path(job.path),
            job.file_format,
            job.compressed,
            job.strict,
        )
        space = default_space(tenant, settings)
        tenant_id, content = tenant.id, job.content_sha256
        run = JobRun(errors=job_queue.retry_notes(job.errors))

    # Progress is saved after a chunk or a vehicle, at most once a second (a transaction per
    # chunk cost a tenth of the reading); whether to stop is checked every time.
    interval = min(1.0, settings.batch_lease_s / 4)
    last_saved = [-interval]

    def save() -> None:
        check()
        now = time.monotonic()
        if now - last_saved[0] >= interval:
            job_queue.save_progress(sessions, claim, run)
            last_saved[0] = now

    # Trips not held in memory wait in a scratch file beside the upload; those left by an
    # earlier attempt at this job (its worker died) are deleted.
    delete_scratch(path)
    store = TripStore(scratch_path(path))
    failed = False
    try:
        try:
            started = time.perf_counter()
            count_file(path, file_format, compressed, strict, space, settings, run, save, store)
            run.progress["read_s"] = round(time.perf_counter() - started, 3)
            if strict and run.progress["errors"]:
                raise BadFileError("strict: the file has bad rows; nothing was applied")
        except BadFileError as error:
            failed = True
            run.error(reason=str(error))
        if not failed:
            started = time.perf_counter()
            group = min(APPLY_GROUP_TRIPS, trips_in_memory(space, settings))
            apply_trips(sessions, tenant_id, space, store, content, run, save, group)
            run.progress["apply_s"] = round(time.perf_counter() - started, 3)
        check()
    finally:
        store.close()
    freeze_new_modules()  # what pyarrow imported on its first use, before the outcome is seen
    job_queue.finish(sessions, claim, run, failed=failed)
    return path
