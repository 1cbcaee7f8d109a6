"""The batch worker: each service process runs one beside its event loop (`run_batch_worker`).

It claims a job, runs it in a thread (`services.batches.process_job`), and looks for the next;
an idle worker looks every `batch_poll_s`, or at once when this process queued a job. It sweeps
the batch directory of orphaned files (`services.uploads.sweep`) when it starts and every
minute while idle. When the service stops, the job it is running gives itself back to the
queue at its next save (within a chunk), so a restarted service resumes it at once.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from pathlib import Path

from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import batch_jobs
from app.services.batches import process_job
from app.services.job_queue import claim_job
from app.services.uploads import sweep

log = logging.getLogger("riskpricing.batches")

_SWEEP_EVERY_S = 60.0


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
    counterpart for the job's thread)."""
    swept_at = -_SWEEP_EVERY_S
    while not stop.is_set():
        try:
            if time.monotonic() - swept_at >= _SWEEP_EVERY_S:
                await asyncio.to_thread(sweep_batch_dir, read_sessions, settings)
                swept_at = time.monotonic()
            queued.clear()
            claim = await asyncio.to_thread(claim_job, read_sessions, sessions, settings)
            if claim is None:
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
            await asyncio.to_thread(process_job, sessions, claim, settings, stopping)
        except asyncio.CancelledError:
            raise
        except Exception:
            log.exception("batch worker")  # the database is away, say: try again shortly
            await asyncio.sleep(settings.batch_poll_s)
