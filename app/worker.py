"""The batch worker: each service process runs one beside its event loop (`run_batch_worker`).

It claims a job (an upload's trip log, or a fleet prior's fit: `services.prior_jobs`), runs it
in a thread (`services.batches.process_job`), and looks for the next; an idle worker looks
every `batch_poll_s`, or at once when this process queued a job. A job that gave itself back
for another tenant's turn is parked here, where it stands, and goes on from there when its
job is claimed again. The worker sweeps the batch directory of orphaned
files (`services.uploads.sweep`) when it starts and every minute while idle. When the service
stops, the job it is running gives itself back to the queue at its next save (within a
chunk), so a restarted service resumes it at once, from there.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import threading
import time
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import batch_jobs
from app.services.batches import Parked, process_job
from app.services.job_queue import claim_job
from app.services.uploads import sweep

log = logging.getLogger("riskpricing.batches")

_SWEEP_EVERY_S = 60.0
#: Attempts a worker holds parked: each holds its file's reader, with chunks read ahead
#: (docs/service.md, "Batch uploads": about 55 MB). Two let two tenants' long jobs alternate
#: at no cost (each is parked while the other runs, both for a moment); a job dropped resumes
#: from the point it kept, reading its counted rows again.
MAX_PARKED = 2


def sweep_batch_dir(read_sessions: sessionmaker[Session], settings: Settings) -> int:
    """Delete the batch directory's orphaned uploads and scratch files."""

    def live_uploads() -> list[str]:
        with read_sessions.begin() as session:
            return [Path(path).name for path in batch_jobs.live_paths(session)]

    return sweep(Path(settings.batch_dir), live_uploads)


async def run_batch_worker(
    read_sessions: sessionmaker[Session],
    sessions: sessionmaker[Session],
    settings: Settings,
    queued: asyncio.Event,
    stop: asyncio.Event,
    stopping: threading.Event,
) -> None:
    """Claim and run batch jobs, one at a time, until `stop` is set (`stopping` is its
    counterpart for the job's thread). The attempts parked for another tenant's turn are
    held by job, at most `MAX_PARKED`, and go on when their job is claimed again."""
    swept_at = -_SWEEP_EVERY_S
    parked: dict[int, Parked] = {}
    try:
        while not stop.is_set():
            try:
                if time.monotonic() - swept_at >= _SWEEP_EVERY_S:
                    await asyncio.to_thread(sweep_batch_dir, read_sessions, settings)
                    swept_at = time.monotonic()
                queued.clear()
                claim = await asyncio.to_thread(claim_job, read_sessions, sessions, settings)
                if claim is None:
                    # Nothing to claim: the parked jobs run elsewhere, or ended.
                    await _drop(parked, keep=0)
                    woken = asyncio.ensure_future(queued.wait())
                    stopped = asyncio.ensure_future(stop.wait())
                    await asyncio.wait(
                        (woken, stopped),
                        timeout=settings.batch_poll_s,
                        return_when=asyncio.FIRST_COMPLETED,
                    )
                    woken.cancel()
                    stopped.cancel()
                    continue
                held = parked.pop(claim.job_pk, None)
                now_parked = await asyncio.to_thread(
                    functools.partial(process_job, read_sessions=read_sessions),
                    sessions,
                    claim,
                    settings,
                    stopping,
                    held,
                )
                if now_parked is not None:
                    parked[claim.job_pk] = now_parked
                    await _drop(parked, keep=MAX_PARKED)
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("batch worker")  # the database is away, say: try again shortly
                await asyncio.sleep(settings.batch_poll_s)
    finally:
        await _drop(parked, keep=0)


async def _drop(parked: dict[int, Parked], *, keep: int) -> None:
    """Let the attempts parked longest go, down to `keep` (closing one stops its reader)."""
    while len(parked) > keep:
        await asyncio.to_thread(parked.pop(next(iter(parked))).drop)
