"""Batch jobs: one attempt at ingesting a stored trip log, and what ends it.

The parts, each in its module: an upload is stored durably (`services.uploads`) and queued
(`services.job_queue`); a worker (`app.worker`) claims it and calls `process_job` here, which
runs the counting pass (`services.batch_counting`, reading the file with `services.trip_logs`
into a scratch `services.trip_store`) and then the apply step (`services.batch_apply`).

An attempt ends in one of five ways:

- The job succeeded, or failed for a fault of its file (`BadFileError`: unreadable, not a trip
  log, over a limit, a bad row in strict mode). The outcome is recorded and the upload deleted.
- It gave the job back at a save, to go on from there later (`services.job_resume`): the
  service is stopping, or another tenant's job is waiting (tenants take turns,
  `batch_jobs.lock_claimable`). Neither counts as a failure or a crash. For another tenant's
  turn the attempt is also parked: `process_job` returns it (`Parked`), held where it stands,
  its reader a chunk ahead; when the worker claims the job again next, the attempt takes its
  point back and goes on without reading its file again. Dropped instead (the worker idles, or
  holds too many), it leaves the job to resume from its point in whichever process claims it.
- It was superseded: its lease ran out and another worker took the job. It stops at its next
  write and leaves the job and its file to the new attempt.
- It met an error of its environment: any database error, or the machine's (the scratch disk
  full, an I/O error; `is_environmental`). The job is given back to the queue with its budget
  untouched, after a heartbeat's pause, and runs again from the start; the trips it applied
  already are skipped as recorded, so no trip is counted twice, and its file is kept.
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
from collections.abc import Callable, Generator
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path
from typing import Literal

from sqlalchemy import exc as sa_exc
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import repositories
from app.db.tables import FLEET_PRIOR
from app.lazy_imports import freeze_new_modules, import_then_freeze
from app.services import job_queue, job_resume, prior_jobs
from app.services.batch_apply import APPLY_GROUP_TRIPS, apply_trips
from app.services.job_queue import Claim, Heartbeat, JobRun, SupersededError
from app.services.state_spaces import space_to_json
from app.services.tenants import TenantRef, default_space
from app.services.trip_store import TripStore
from app.services.uploads import delete_job_files, scratch_path

log = logging.getLogger("riskpricing.batches")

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


@dataclass
class _Attempt:
    """What a job's steps run as: the claim and its heartbeat (a parked attempt that goes on
    has new ones), and whether the service is stopping."""

    claim: Claim
    heartbeat: Heartbeat
    stopping: threading.Event

    def check(self) -> None:
        if self.heartbeat.lost:
            raise SupersededError(self.claim.job_pk)


#: A job's steps (`_process`): they yield where the job was given back for another tenant's
#: turn (what they yield takes the job's point back, if it is still there), and return the
#: upload's path once the job has ended (None: given back for a shutdown).
Steps = Generator[Callable[[], bool], None, Path | None]


@dataclass
class Parked:
    """An attempt that gave its job back for another tenant's turn, held where it stands."""

    steps: Steps
    attempt: _Attempt
    take_back: Callable[[], bool]

    def drop(self) -> None:
        """Let it go: the attempt that claims the job next resumes from its point."""
        self.steps.close()


def process_job(
    sessions: sessionmaker[Session],
    claim: Claim,
    settings: Settings,
    stopping: threading.Event | None = None,
    parked: Parked | None = None,
    *,
    read_sessions: sessionmaker[Session] | None = None,
) -> Parked | None:
    """Run one attempt at a claimed job (or, `parked`, go on with the attempt that gave it
    back, if this claim is the next and its point is still there) and record how it ended (in
    a worker thread; see the module docstring). `stopping`, once set, makes the attempt give
    its job back at its next save. Returns the attempt if it is parked. A fleet prior's job
    (`services.prior_jobs`) reads its fleet in `read_sessions` (default: `sessions`) and is
    never given back."""
    stopping = stopping or threading.Event()
    try:
        with Heartbeat(sessions, claim, settings) as heartbeat:
            if claim.kind == FLEET_PRIOR:
                prior_jobs.run(read_sessions or sessions, sessions, claim, settings)
                return None
            if (
                parked is not None
                and claim.attempt == parked.attempt.claim.attempt + 1
                and parked.take_back()
            ):
                attempt, steps = parked.attempt, parked.steps
                attempt.claim, attempt.heartbeat, attempt.stopping = claim, heartbeat, stopping
            else:
                if parked is not None:
                    parked.drop()
                attempt = _Attempt(claim, heartbeat, stopping)
                steps = _process(sessions, attempt, settings)
            try:
                take_back = next(steps)
            except StopIteration as end:
                ended = end.value
            else:
                log.info("batch job %s: given back for another tenant's turn", claim.job_pk)
                return Parked(steps, attempt, take_back)
        if ended is None:
            log.info("batch job %s: the service is stopping; job given back", claim.job_pk)
        else:
            delete_job_files(ended)
    except SupersededError:
        log.warning("batch job %s: attempt %s was taken over; stopped", *_named(claim))
    except Exception as error:
        reason = f"{type(error).__name__}: {error}"
        if is_environmental(error):
            log.warning("batch job %s: given back, to retry: %s", claim.job_pk, reason)
            _give_back(sessions, claim, settings, stopping, reason=reason)
            return None
        log.exception("batch job %s: attempt %s failed", *_named(claim))
        try:
            given_up = job_queue.record_failure(sessions, claim, reason, settings)
        except SupersededError:
            return None
        if given_up is not None:
            delete_job_files(given_up)
    return None


def _named(claim: Claim) -> tuple[int, int]:
    return claim.job_pk, claim.attempt


def _give_back(
    sessions: sessionmaker[Session],
    claim: Claim,
    settings: Settings,
    stopping: threading.Event,
    *,
    reason: str | None,
    run: JobRun | None = None,
) -> None:
    """Release the job: at once when it was given back at a save (`reason` None; `run`, the
    progress it goes on from), else to be claimed again after a heartbeat's pause, so that a
    job whose error repeats waits its turn behind the others instead of taking the worker
    back at once. Retried for as long as the database is away (unless the service is
    stopping), so that an outage is not taken for a crash: a job whose lease ran out with no
    outcome recorded counts as one (`job_queue.claim_job`)."""
    not_before = None if reason is None else timedelta(seconds=settings.batch_lease_s / 4)
    pause = 0.05
    while True:
        try:
            job_queue.release(sessions, claim, after=not_before, reason=reason, run=run)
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


def _process(sessions: sessionmaker[Session], attempt: _Attempt, settings: Settings) -> Steps:
    """Count the job's file, apply it and record the outcome: the upload's path. At each save
    the job may be given back (`_Saves`), its point kept (`_GivingBack.give_back_at`)."""
    # pyarrow, which reads the file, and pandas, which pyarrow imports at its first conversion:
    # imported by a process's first job, and frozen (app.lazy_imports)
    import_then_freeze("app.services.batch_counting", "pyarrow.pandas_compat")
    from app.services.batch_counting import count_file, trips_in_memory
    from app.services.trip_logs import BadFileError, FileLimitError

    with sessions.begin() as session:
        job = job_queue.owned(session, attempt.claim)
        tenant = TenantRef.of(repositories.get_tenant(session, job.tenant_id))
        path, file_format, compressed, strict = (
            Path(job.path),
            job.file_format,
            job.compressed,
            job.strict,
        )
        space = default_space(tenant, settings)
        tenant_id, content = tenant.id, job.content_sha256
        notes = job_queue.retry_notes(job.errors)

    # The point an earlier attempt gave the job back at, if one is kept (else the scratch
    # files of earlier attempts are deleted); trips not held in memory wait in the store.
    counting = {
        "space": space_to_json(space),
        "density_bin_veh_per_km": settings.density_bin_veh_per_km,
    }
    taken = job_resume.take(path, counting)
    if taken is None:
        store = TripStore(scratch_path(path))
        point = job_resume.Point("read", 0, job_queue.empty_progress(), notes)
    else:
        store, point = taken
    run = JobRun(
        progress=dict(point.progress),
        errors=point.errors + [note for note in notes if note not in point.errors],
        applied_through=point.after,
    )
    reread = point.rows if point.phase == "read" else 0
    saves = _Saves(sessions, attempt, settings, run, reread=reread)  # the first call saves
    giving = _GivingBack(sessions, attempt, settings, path, store, counting, run, saves)
    failed = False
    try:
        if point.phase == "read":
            giving.clock.start("read")
            try:
                rows = count_file(
                    path,
                    file_format,
                    compressed,
                    strict,
                    space,
                    settings,
                    run,
                    store,
                    counted_rows=point.rows,
                )
                for settle in rows:
                    if (why := saves()) is not None:
                        settle()
                        if not (yield from giving.give_back_at("read", why)):
                            return None
                if strict and run.progress["errors"]:
                    raise BadFileError("strict: the file has bad rows; nothing was applied")
            except BadFileError as error:
                failed = True
                limit = (
                    {"field": error.field, "limit": error.limit}
                    if isinstance(error, FileLimitError)
                    else {}
                )
                run.error(**limit, reason=str(error))
            giving.clock.stop()
        if not failed:
            giving.clock.start("apply")
            group = min(APPLY_GROUP_TRIPS, trips_in_memory(space, settings))
            for _ in apply_trips(sessions, tenant_id, space, store, content, run, group):
                if (why := saves()) is not None and not (
                    yield from giving.give_back_at("apply", why)
                ):
                    return None
            giving.clock.stop()
    finally:
        store.close()
    freeze_new_modules()  # what pyarrow imported on its first use, before the outcome is seen
    job_queue.finish(sessions, attempt.claim, run, failed=failed)
    return path


@dataclass
class _GivingBack:
    """What `_process` gives its job back with, at a save."""

    sessions: sessionmaker[Session]
    attempt: _Attempt
    settings: Settings
    path: Path
    store: TripStore
    counting: dict[str, object]
    run: JobRun
    saves: _Saves

    def __post_init__(self) -> None:
        self.clock = _Clock(self.run)

    def give_back_at(
        self, phase: Literal["read", "apply"], why: Literal["stopping", "turn"]
    ) -> Generator[Callable[[], bool], None, bool]:
        """Give the job back here (its store holds every row counted), its point kept. For a
        shutdown, False. For another tenant's turn, park: yield what takes the point back,
        and True once the attempt goes on from it."""
        self.clock.stop()
        run, claim = self.run, self.attempt.claim
        rows = int(run.progress["rows_read"])
        point = job_resume.Point(phase, rows, run.progress, run.errors, run.applied_through)
        job_resume.keep(self.store, self.path, claim.attempt, point, self.counting)
        _give_back(self.sessions, claim, self.settings, self.attempt.stopping, reason=None, run=run)
        if why == "stopping":
            return False
        yield lambda: job_resume.take_back(self.store, self.path, claim.attempt)
        self.saves.restart()
        self.saves()
        self.clock.start(phase)
        return True


class _Clock:
    """The time a job spends in each phase (progress read_s, apply_s), over its attempts."""

    def __init__(self, run: JobRun) -> None:
        self._run = run
        self._phase: str | None = None
        self._since = 0.0

    def start(self, phase: str) -> None:
        self._phase, self._since = phase, time.perf_counter()

    def stop(self) -> None:
        if self._phase is not None:
            name = f"{self._phase}_s"
            spent = time.perf_counter() - self._since
            self._run.progress[name] = round(self._run.progress[name] + spent, 3)
            self._phase = None


class _Saves:
    """An attempt's saves: whether it was taken over is checked every time, and whether the
    service is stopping ("stopping": the job is given back). Progress is saved at most once
    a second (a transaction per chunk cost a tenth of the reading), and then, if another
    tenant's job waits, the job is given back for that tenant's turn ("turn"), once it has
    had a turn of a second itself (so a job of a few rows never gives itself back).

    An attempt that resumed a job by reading its counted rows again (`reread`) does not give
    it back until it has counted new rows for as long as that took, so that at least half of
    its turn goes to new rows however far into its file the job is."""

    def __init__(
        self,
        sessions: sessionmaker[Session],
        attempt: _Attempt,
        settings: Settings,
        run: JobRun,
        *,
        reread: int,
    ) -> None:
        self._sessions, self._attempt, self._run = sessions, attempt, run
        self._interval = min(1.0, settings.batch_lease_s / 4)
        self._reread = reread
        self._started = self._last = 0.0
        self._caught_up_at: float | None = None
        self.restart()
        if reread:
            self._caught_up_at = None  # until a save finds it past the rows read again

    def restart(self) -> None:
        """A new turn begins, with nothing to read again: the next call saves."""
        self._started = self._caught_up_at = time.monotonic()
        self._last = -self._interval

    def __call__(self) -> Literal["stopping", "turn"] | None:
        self._attempt.check()
        if self._attempt.stopping.is_set():
            return "stopping"
        now = time.monotonic()
        if now - self._last < self._interval:
            return None
        others_waiting = job_queue.save_progress(self._sessions, self._attempt.claim, self._run)
        self._last = now
        if self._caught_up_at is None and self._run.progress["rows_read"] > self._reread:
            self._caught_up_at = now
        return "turn" if others_waiting and self._turn_done(now) else None

    def _turn_done(self, now: float) -> bool:
        """Whether the attempt has had its turn: a save's interval, and as long counting new
        rows as it took to read its old ones again."""
        if self._caught_up_at is None or now - self._started < self._interval:
            return False
        return now - self._caught_up_at >= self._caught_up_at - self._started
