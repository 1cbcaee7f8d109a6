"""Batch uploads of trip logs: stored durably, then ingested by a worker as a job.

An upload is streamed to a file in `batch_dir` (hashed on the way, fsynced) before the job row
is committed and the client gets its 202; nothing is held in memory. A worker claims queued jobs
(on PostgreSQL with FOR UPDATE SKIP LOCKED, so several processes share the work; a job is
leased, and a job whose lease ran out, because its worker died, is taken over) and reads the
file in chunks with pyarrow. Rows are grouped by (vehicle, trip) into a `models.TripCounter`,
which counts every trip exactly as if it had been posted alone however its rows are spread over
chunks; trips beyond the job's memory budget are suspended to a scratch file (`TripStore`) and
resumed when their rows come. A bad row fails its trip (its line goes to the error report)
while the other trips go on; in strict mode it fails the job and nothing is applied. At the end
each vehicle's new trips are applied in transactions of up to APPLY_GROUP_TRIPS (fewer if the
budget holds fewer), with the same unique (vehicle, trip_id) rule as single posts, so an upload
repeated, or a job retried after a crash, counts no trip twice; a job that did not finish in
`batch_max_attempts` attempts is failed.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import itertools
import logging
import operator
import os
import queue
import re
import sqlite3
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable, Generator, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import astuple, dataclass, field
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pa_csv
import pyarrow.json as pa_json
import pyarrow.parquet as pq
from sqlalchemy import Select, or_, select
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import repositories
from app.db.base import utc_now
from app.db.tables import BatchJob, Tenant
from app.errors import FieldIssue, InvalidInputError, NotFoundError, PayloadTooLargeError
from app.schemas.batches import BatchJobOut
from app.services.codec import space_from_json
from app.services.ingest import add_counts, default_space, lock_vehicle, trip_summary_json
from app.services.tenants import TenantRef
from app.services.trip_store import Key, TripStore
from models import (
    InvalidTelemetryError,
    StateSpace,
    Telemetry,
    TransitionCounts,
    TripCounter,
    TripSummary,
)

log = logging.getLogger("riskpricing.batches")
T = TypeVar("T")

FORMATS = {
    "text/csv": "csv",
    "application/x-ndjson": "ndjson",
    "application/vnd.apache.parquet": "parquet",
}
FLOAT_COLUMNS = (
    "t_s",
    "x_follow_m",
    "v_follow_mps",
    "x_lead_m",
    "v_lead_mps",
    "length_m",
    "gap_m",
    "ttc_s",
    "density_veh_per_km",
)
KEY_COLUMNS = ("vehicle_id", "trip_id")
#: Vehicle and trip ids are identifiers, as in the API's paths and bodies (schemas.common).
_IDENTIFIER = re.compile(r"[A-Za-z0-9._:\-]{1,128}")
_NOT_IDENTIFIERS = "vehicle_id and trip_id must be 1 to 128 of A-Z a-z 0-9 . _ : -"
#: The error report keeps this many entries; `errors` in the progress counts them all.
MAX_REPORTED_ERRORS = 1000


def _job_out(job: BatchJob) -> BatchJobOut:
    return BatchJobOut(
        job_id=job.job_id,
        status=job.status,
        file_format=job.file_format,
        compressed=job.compressed,
        strict=job.strict,
        size_bytes=job.size_bytes,
        content_sha256=job.content_sha256,
        attempts=job.attempts,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
        progress=job.progress,
        errors=job.errors,
    )


@dataclass(frozen=True)
class StoredUpload:
    """An upload on disk: where, how big, its hash."""

    path: Path
    size_bytes: int
    content_sha256: str


#: The upload is written in blocks of this size, by a thread, while the next block arrives.
_WRITE_BLOCK = 8 << 20
#: Every this many bytes written, the disk is asked (by another thread) to catch up, so that
#: the final fsync waits for the last stretch only, not the whole file.
_SYNC_EVERY = 64 << 20


class _UploadFile:
    """A new upload file: blocks are hashed and written in a worker thread (both release the
    GIL), and flushed to disk as it goes."""

    def __init__(self, path: Path) -> None:
        self.file = path.open("wb")
        self.digest = hashlib.sha256()
        self.unsynced = 0

    def write(self, block: bytearray) -> bool:
        """Write a block; True when enough is unsynced for a background fdatasync."""
        self.digest.update(block)
        self.file.write(block)
        self.file.flush()
        self.unsynced += len(block)
        if self.unsynced < _SYNC_EVERY:
            return False
        self.unsynced = 0
        return True

    def sync(self) -> None:
        os.fdatasync(self.file.fileno())


async def store_upload(chunks: AsyncIterator[bytes], settings: Settings) -> StoredUpload:
    """Stream the body to a new file in batch_dir, hashing it, and make it durable.

    Receiving, hashing and writing, and flushing to disk overlap: the event loop gathers the
    next block while a thread hashes and writes the last one and another flushes what has
    been written; at most two blocks are held in memory. The threads are the upload's own,
    so that whatever ends it (an error, a disconnect, a cancelled task) the file is closed
    only after they have finished with it.
    """
    directory = Path(settings.batch_dir)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"upload-{uuid.uuid4().hex}.part"
    upload = _UploadFile(path)
    threads = ThreadPoolExecutor(max_workers=2, thread_name_prefix="upload")
    writing: Future[bool] | None = None
    syncing: Future[None] | None = None
    size = 0

    async def settle() -> None:
        """Wait for the block being written (and start a flush if it asks for one)."""
        nonlocal writing, syncing
        if writing is not None:
            wants_sync = await asyncio.wrap_future(writing)
            writing = None
            if wants_sync and (syncing is None or syncing.done()):
                if syncing is not None:
                    await asyncio.wrap_future(syncing)
                syncing = threads.submit(upload.sync)

    try:
        try:
            block = bytearray()
            async for chunk in chunks:
                size += len(chunk)
                if size > settings.max_batch_bytes:
                    raise PayloadTooLargeError(
                        f"the upload exceeds {settings.max_batch_bytes} bytes"
                    )
                block += chunk
                if len(block) >= _WRITE_BLOCK:
                    await settle()
                    writing = threads.submit(upload.write, block)
                    block = bytearray()
            await settle()
            if block:
                await asyncio.wrap_future(threads.submit(upload.write, block))
            if syncing is not None:
                await asyncio.wrap_future(syncing)
            await asyncio.wrap_future(threads.submit(os.fsync, upload.file.fileno()))
        finally:
            # Whatever went wrong, the file is closed only once no thread uses it (this
            # waits for at most one write and one flush).
            threads.shutdown(wait=True)
            upload.file.close()
        final = path.with_suffix(".upload")
        path.rename(final)
        _fsync_directory(directory)
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    if size == 0:
        final.unlink(missing_ok=True)
        raise InvalidInputError("body: the upload is empty", [FieldIssue("body", "empty")])
    return StoredUpload(final, size, upload.digest.hexdigest())


def _fsync_directory(directory: Path) -> None:
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


#: What a job id is: "b_" and 32 lowercase hex digits, as `create_job` issues them. A path
#: segment of another shape is a 422 naming it (an unknown one of this shape is a 404).
JOB_ID_PATTERN = r"^b_[0-9a-f]{32}$"


def create_job(
    session: Session,
    tenant: TenantRef,
    upload: StoredUpload,
    *,
    file_format: str,
    compressed: bool,
    strict: bool,
    idempotency_key: str | None,
) -> tuple[BatchJobOut, bool]:
    """The job of a stored upload; with a known Idempotency-Key, the existing job instead.

    Returns the job and whether it is new. The same key with another file is a 422.
    """
    if idempotency_key is not None:
        existing = session.scalar(
            select(BatchJob).where(
                BatchJob.tenant_id == tenant.id, BatchJob.idempotency_key == idempotency_key
            )
        )
        if existing is not None:
            upload.path.unlink(missing_ok=True)
            if existing.content_sha256 != upload.content_sha256:
                raise InvalidInputError(
                    "Idempotency-Key was used before with a different upload",
                    [FieldIssue("Idempotency-Key", "reused with a different upload")],
                )
            return _job_out(existing), False
    job = BatchJob(
        job_id="b_" + uuid.uuid4().hex,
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
        progress=_empty_progress(),
        errors=[],
    )
    session.add(job)
    session.flush()
    return _job_out(job), True


def _empty_progress() -> dict[str, Any]:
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


def read_job(session: Session, tenant: TenantRef, job_id: str) -> BatchJobOut:
    """A job of this tenant."""
    job = session.scalar(
        select(BatchJob).where(BatchJob.tenant_id == tenant.id, BatchJob.job_id == job_id)
    )
    if job is None:
        raise NotFoundError(f"batch job {job_id!r} not found")
    return _job_out(job)


def _claimable(now: datetime) -> Select[Any]:
    return (
        select(BatchJob)
        .where(
            or_(
                BatchJob.status == "queued",
                (BatchJob.status == "running") & (BatchJob.lease_until < now),
            )
        )
        .order_by(BatchJob.id)
        .limit(1)
    )


@dataclass(frozen=True)
class Claim:
    """A job leased by `claim_job`: its primary key and which attempt this is. A worker
    writes to the job only while the attempt is still the job's (`_owned`)."""

    job_pk: int
    attempt: int


def claim_job(
    read_sessions: sessionmaker[Session], sessions: sessionmaker[Session], settings: Settings
) -> Claim | None:
    """Lease the oldest queued job (or one whose worker's lease ran out).

    A job that has had `batch_max_attempts` attempts already is failed instead (its upload and
    scratch files are deleted), and the next one claimed. A plain read looks first, so an
    idle worker never takes SQLite's write lock.
    """
    with read_sessions.begin() as session:
        if session.scalar(_claimable(utc_now())) is None:
            return None
    with sessions.begin() as session:
        now = utc_now()
        query = _claimable(now)
        if session.get_bind().dialect.name == "postgresql":
            query = query.with_for_update(skip_locked=True)
        job = session.scalar(query)
        if job is None:
            return None
        if job.attempts >= settings.batch_max_attempts:
            job.status = "failed"
            job.finished_at = now
            job.lease_until = None
            job.errors = [
                {
                    "reason": f"the job did not finish in {job.attempts} attempts (its worker "
                    "stopped, or met an error: see the service's log); nothing more is applied, "
                    "trips applied before are kept: upload the file again to finish it"
                }
            ]
            given_up: Path | None = Path(job.path)
        else:
            job.status = "running"
            job.attempts += 1
            job.lease_until = now + timedelta(seconds=settings.batch_lease_s)
            job.started_at = job.started_at or now
            job.progress = _empty_progress()
            job.errors = []
            given_up = None
        claim = Claim(job.id, job.attempts)
    if given_up is not None:
        given_up.unlink(missing_ok=True)
        _delete_scratch(given_up)
        return claim_job(read_sessions, sessions, settings)  # the next job, if any
    return claim


@dataclass
class _Run:
    """What a job has seen so far."""

    progress: dict[str, Any] = field(default_factory=_empty_progress)
    errors: list[dict[str, Any]] = field(default_factory=list)

    def error(self, **entry: Any) -> None:
        self.progress["errors"] += 1
        if len(self.errors) < MAX_REPORTED_ERRORS:
            self.errors.append(entry)


class _JobFailedError(Exception):
    """Strict mode met a bad row, or the file cannot be read at all."""


class _SupersededError(Exception):
    """The job is no longer this attempt's: its lease ran out and another worker took it over
    (or gave it up)."""


def _owned(session: Session, claim: Claim) -> BatchJob:
    """The claimed job, locked, if it is still this attempt's; else _SupersededError."""
    job = session.get(BatchJob, claim.job_pk, with_for_update=True)
    if job is None or job.status != "running" or job.attempts != claim.attempt:
        raise _SupersededError(claim.job_pk)
    return job


def process_job(sessions: sessionmaker[Session], claim: Claim, settings: Settings) -> None:
    """Ingest a claimed job's file and record the outcome (run in a worker thread).

    If the job is taken over meanwhile (this worker stalled past its lease), the run stops at
    its next save and leaves the job, and its file, to the new attempt."""
    try:
        _process(sessions, claim, settings)
    except _SupersededError:
        log.warning("batch job %s: attempt %s was taken over; stopped", *astuple(claim))


def _process(sessions: sessionmaker[Session], claim: Claim, settings: Settings) -> None:
    with sessions.begin() as session:
        job = _owned(session, claim)
        row = session.get(Tenant, job.tenant_id)
        assert row is not None
        tenant = TenantRef.of(row)
        path, file_format, compressed, strict = (
            Path(job.path),
            job.file_format,
            job.compressed,
            job.strict,
        )
        space = default_space(tenant, settings)
        tenant_id, content = tenant.id, job.content_sha256
    run = _Run()
    status = "succeeded"

    # Progress (and the lease) are saved after a chunk or a vehicle, at most every
    # `interval` seconds: a transaction per chunk cost a tenth of the reading.
    interval = min(1.0, settings.batch_lease_s / 4)
    last_saved = [-interval]

    def save() -> None:
        now = time.monotonic()
        if now - last_saved[0] >= interval:
            _save_progress(sessions, claim, run, settings)
            last_saved[0] = now

    # Trips not held in memory wait in a scratch file beside the upload; one left by an
    # earlier attempt at this job (its worker died) is deleted.
    _delete_scratch(path)
    store = TripStore(path.with_name(f"{path.name}.{uuid.uuid4().hex}.trips"))
    try:
        try:
            started = time.perf_counter()
            _count_file(path, file_format, compressed, strict, space, settings, run, save, store)
            run.progress["read_s"] = round(time.perf_counter() - started, 3)
            if strict and run.progress["errors"]:
                raise _JobFailedError("strict: the file has bad rows; nothing was applied")
        except _JobFailedError as exc:
            status = "failed"
            run.error(reason=str(exc))
        except (sqlite3.Error, _SupersededError):
            raise  # not the upload's fault: the job is run again, its file kept
        except Exception as exc:
            log.exception("batch job %s: the file could not be read", claim.job_pk)
            status = "failed"
            run.error(reason=f"the file could not be read: {type(exc).__name__}: {exc}")
        if status == "succeeded":
            # A database failure here propagates: the job keeps its file and, when its lease
            # runs out, is run again (trips applied meanwhile are then skipped as recorded).
            started = time.perf_counter()
            group = min(APPLY_GROUP_TRIPS, trips_in_memory(space, settings))
            _apply(sessions, tenant_id, space, store, content, run, save, group)
            run.progress["apply_s"] = round(time.perf_counter() - started, 3)
    finally:
        store.close()
    with sessions.begin() as session:
        job = _owned(session, claim)
        job.status = status
        job.progress = run.progress
        job.errors = run.errors
        job.finished_at = utc_now()
        job.lease_until = None
    path.unlink(missing_ok=True)


def _delete_scratch(upload: Path) -> None:
    """Delete the scratch files of earlier attempts at the job of this upload."""
    for leftover in upload.parent.glob(f"{upload.name}.*.trips"):
        leftover.unlink(missing_ok=True)


def _save_progress(
    sessions: sessionmaker[Session], claim: Claim, run: _Run, settings: Settings
) -> None:
    with sessions.begin() as session:
        job = _owned(session, claim)
        job.progress = dict(run.progress)
        job.errors = list(run.errors)
        job.lease_until = utc_now() + timedelta(seconds=settings.batch_lease_s)


def _batches(
    path: Path, file_format: str, compressed: bool, chunk_rows: int
) -> Iterator[tuple[pa.RecordBatch, int]]:
    """The file's rows in record batches of about `chunk_rows`, each with how many of the
    file's bytes it took to reach its end (Parquet: in proportion to the rows)."""
    if file_format == "parquet":
        if compressed:
            raise _JobFailedError(
                "gzip-compressed Parquet is not supported (Parquet compresses "
                "its own pages): upload the file as it is"
            )
        # Without pre-buffering, and with a small read buffer, a row group is not held whole:
        # measured 18 MB instead of 353 MB of Arrow memory on a 10M-row log, and faster. Key
        # columns stored as strings are read as the dictionaries Parquet keeps them in.
        names = pq.read_schema(path).names
        parquet = pq.ParquetFile(
            path,
            pre_buffer=False,
            buffer_size=1 << 20,
            read_dictionary=[name for name in KEY_COLUMNS if name in names],
        )
        size, total_rows, rows = path.stat().st_size, max(1, parquet.metadata.num_rows), 0
        for batch in parquet.iter_batches(batch_size=chunk_rows):
            rows += batch.num_rows
            yield batch, min(size, size * rows // total_rows)
        return
    raw = pa.OSFile(str(path), "rb")
    stream = pa.CompressedInputStream(raw, "gzip") if compressed else raw
    # Small blocks keep the reader's memory small (1 MiB blocks: 38 MB of Arrow memory on a
    # 10M-row CSV, 16 MiB blocks: 610 MB); they are gathered into chunks of chunk_rows.
    block = 1 << 20
    if file_format == "csv":
        reader = pa_csv.open_csv(
            stream,
            read_options=pa_csv.ReadOptions(block_size=block),
            convert_options=pa_csv.ConvertOptions(
                column_types={
                    **{name: pa.float64() for name in FLOAT_COLUMNS},
                    **{name: pa.dictionary(pa.int32(), pa.string()) for name in KEY_COLUMNS},
                },
                strings_can_be_null=False,
            ),
        )
    else:
        reader = pa_json.open_json(
            stream,
            read_options=pa_json.ReadOptions(block_size=block),
            parse_options=pa_json.ParseOptions(
                explicit_schema=pa.schema(
                    [(name, pa.string()) for name in KEY_COLUMNS]
                    + [(name, pa.float64()) for name in FLOAT_COLUMNS]
                )
            ),
        )
    # The reader's blocks are gathered, and cut, into chunks of chunk_rows.
    pending: list[pa.RecordBatch] = []
    gathered = 0
    for batch in reader:
        pending.append(batch)
        gathered += batch.num_rows
        if gathered >= chunk_rows:
            rows = _gather(pending)
            whole = rows.num_rows - rows.num_rows % chunk_rows
            for start in range(0, whole, chunk_rows):
                yield rows.slice(start, chunk_rows), raw.tell()
            rest = rows.slice(whole)
            pending, gathered = ([rest] if rest.num_rows else []), rest.num_rows
    if pending:
        yield _gather(pending), raw.tell()


_END = object()


def _read_ahead(items: Iterator[T], *, depth: int) -> Generator[T, None, None]:
    """`items`, produced by a thread up to `depth` ahead: pyarrow decodes (without the GIL)
    while this thread counts. An exception in the producer is raised here; stopping early
    stops the producer."""
    handoff: queue.Queue[Any] = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def offer(item: Any) -> bool:
        """Hand one item over, unless the consumer has stopped."""
        while not stop.is_set():
            try:
                handoff.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not offer(item):
                    return
            offer(_END)
        except BaseException as exc:  # handed to the consumer, which raises it
            offer(exc)

    producer = threading.Thread(target=produce, name="batch-reader", daemon=True)
    producer.start()
    try:
        while (item := handoff.get()) is not _END:
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        producer.join()


def _gather(batches: list[pa.RecordBatch]) -> pa.RecordBatch:
    """One record batch of several (columns made contiguous)."""
    if len(batches) == 1:
        return batches[0]
    return pa.Table.from_batches(batches).combine_chunks().to_batches()[0]


def trips_in_memory(space: StateSpace, settings: Settings) -> int:
    """How many trips a job holds open: its memory budget over a trip's footprint, as
    measured (about 5 KB at D = 10: the counter's (D+3)^2 counts and a few words, twice over
    since its arrays grow by doubling, and the bookkeeping here)."""
    footprint = 16 * space.n_states * (space.n_states + 2) + 2048
    return max(1, int(settings.batch_trip_memory_mb * 2**20) // footprint)


def _count_file(
    path: Path,
    file_format: str,
    compressed: bool,
    strict: bool,
    space: StateSpace,
    settings: Settings,
    run: _Run,
    save_progress: Callable[[], None],
    store: TripStore,
) -> None:
    """Count every trip of the file into `store`; failed trips are reported and left out.

    At most `trips_in_memory` trips are held open, and as many more as a part of a chunk
    brings (a chunk with rows of more trips is counted in parts of at most that many): after
    each part, the trips that have gone longest without a row are suspended to the store,
    and resumed when a row of theirs comes. At the end every trip is in the store, counted
    to its last row (and not finished: `_apply` does that, a group at a time)."""
    counter = TripCounter(space)
    cap = trips_in_memory(space, settings)
    trips = _OpenTrips(counter, store, run)
    line_offset = 2 if file_format == "csv" else 1  # the CSV header is line 1
    rows_before = 0
    source: str | None = None
    chunks = _batches(path, file_format, compressed, settings.batch_chunk_rows)
    for batch, bytes_read in _read_ahead(chunks, depth=2):
        names = set(batch.schema.names)
        missing = [name for name in (*KEY_COLUMNS, "t_s") if name not in names]
        if missing:
            raise _JobFailedError(f"the file has no column {', '.join(missing)}")
        if source is None:
            # The TTC source is the file's: a ttc_s column, else a gap_m column, else positions.
            source = "ttc_s" if "ttc_s" in names else "gap_m" if "gap_m" in names else "positions"
        vehicle_codes, vehicles = _dictionary_codes(batch.column("vehicle_id"))
        trip_codes, trip_ids = _dictionary_codes(batch.column("trip_id"))
        columns = {name: _floats(batch, name) for name in FLOAT_COLUMNS if name in names}
        pairs = _pair_codes(vehicle_codes, trip_codes)
        for begin, end in _slices(pairs, cap):
            first_line = rows_before + line_offset + begin
            rows = _trip_rows(
                pairs[begin:end],
                vehicle_codes[begin:end],
                trip_codes[begin:end],
                vehicles,
                trip_ids,
                functools.partial(trips.resolve, first_line=first_line),
            )
            missing_key = (vehicle_codes[begin:end] < 0) | (trip_codes[begin:end] < 0)
            for position in np.flatnonzero(missing_key):
                rows[position] = -1
                run.error(
                    line=int(first_line + position), reason="vehicle_id and trip_id are required"
                )
            part = (
                columns
                if (begin, end) == (0, pairs.size)
                else {name: values[begin:end] for name, values in columns.items()}
            )
            _add_chunk(trips, part, rows, rows >= 0, source, run, strict, first_line)
            trips.suspend_idle(keep=rows, above=cap)
        rows_before += batch.num_rows
        run.progress["rows_read"] = rows_before
        run.progress["bytes_read"] = bytes_read
        save_progress()
    trips.suspend_idle(keep=np.empty(0, dtype=np.int64), above=0)


class _OpenTrips:
    """The job's trips open in its counter, by key, and the way to and from its store."""

    def __init__(self, counter: TripCounter, store: TripStore, run: _Run) -> None:
        self.counter = counter
        self.store = store
        self.run = run
        self.index_of: dict[Key, int] = {}
        self.key_of: dict[int, Key] = {}
        self.last_used: dict[int, int] = {}  # trip index -> the chunk that last had its rows
        self.chunk = 0

    def resolve(self, keys: list[Key], rows: list[int], *, first_line: int) -> list[int]:
        """The counter's index of each key's trip (opened, or resumed from the store); -1 for
        a trip that failed. `rows` are the keys' first rows in the part of a chunk that starts
        at line `first_line`: a new trip whose ids are not identifiers fails there."""
        self.chunk += 1
        absent = list(dict.fromkeys(key for key in keys if key not in self.index_of))
        stored = self.store.get(absent)
        resumed = {key: state for key, state in stored.items() if state is not None}
        if resumed:
            opened = self.counter.resume(list(resumed.values()))
            for key, trip in zip(resumed, opened.tolist(), strict=True):
                self._enter(key, trip)
        new = [key for key in absent if key not in stored]
        malformed = {key for key in new if not all(map(_IDENTIFIER.fullmatch, key))}
        if malformed:
            line_of = dict(zip(keys, rows, strict=True))
            for vehicle_id, trip_id in malformed:
                self.run.error(
                    line=first_line + line_of[(vehicle_id, trip_id)],
                    vehicle_id=vehicle_id[:200],  # as much as a report needs
                    trip_id=trip_id[:200],
                    reason=_NOT_IDENTIFIERS,
                )
            self.store.put([(*key, None) for key in malformed])
            self.run.progress["trips_seen"] += len(malformed)
            self.run.progress["trips_failed"] += len(malformed)
            new = [key for key in new if key not in malformed]
        if new:
            for key, trip in zip(new, self.counter.open_many(len(new)).tolist(), strict=True):
                self._enter(key, trip)
            self.run.progress["trips_seen"] += len(new)
        result = []
        for key in keys:
            trip = self.index_of.get(key, -1)
            if trip >= 0:
                self.last_used[trip] = self.chunk
            result.append(trip)
        return result

    def _enter(self, key: Key, trip: int) -> None:
        self.index_of[key] = trip
        self.key_of[trip] = key

    def fail(self, trip: int) -> Key:
        """Drop a trip that has a bad row (it is reported, not applied); its key."""
        key = self.key_of.pop(trip)
        del self.index_of[key]
        del self.last_used[trip]
        self.counter.finish(trip)  # frees its index
        self.store.put([(*key, None)])
        return key

    def suspend_idle(self, *, keep: np.ndarray[Any, np.dtype[np.int64]], above: int) -> None:
        """With more than `above` trips open, suspend to the store those that went longest
        without a row, down to half of `above`, except the trips of `keep`."""
        if len(self.index_of) <= above:
            return
        kept = set(np.unique(keep[keep >= 0]).tolist())
        idle = sorted(
            (trip for trip in self.last_used if trip not in kept), key=self.last_used.__getitem__
        )
        leaving = idle[: len(self.index_of) - above // 2]
        records = self.counter.suspend(leaving)
        entries = []
        for trip, record in zip(leaving, records, strict=True):
            key = self.key_of.pop(trip)
            del self.index_of[key], self.last_used[trip]
            entries.append((*key, record))
        self.store.put(entries)


def _dictionary_codes(column: pa.Array) -> tuple[np.ndarray[Any, np.dtype[np.int64]], pa.Array]:
    """A key column as dictionary codes (-1 where null or empty) and the dictionary (strings).

    Parquet and CSV key columns arrive dictionary-encoded already; other columns are encoded
    here (one column at a time: cheaper than joining the two keys into strings). A Parquet
    dictionary covers its whole row group, so its values are converted only where used."""
    if not pa.types.is_dictionary(column.type):
        column = pc.dictionary_encode(column)
    indices = column.indices.fill_null(-1) if column.indices.null_count else column.indices
    codes = np.asarray(indices.to_numpy(zero_copy_only=False), dtype=np.int64)
    values = column.dictionary
    if not pa.types.is_string(values.type):
        values = pc.cast(values, pa.string())
    lengths = pc.binary_length(values).fill_null(1)  # (a str operand would cost 150 µs)
    empty = np.flatnonzero(lengths.to_numpy(zero_copy_only=False) == 0)
    if empty.size:  # an empty id (as CSV gives a blank field) is a missing one
        codes = np.where(np.isin(codes, empty), -1, codes)
    return codes, values


def _pair_codes(
    vehicle_codes: np.ndarray[Any, np.dtype[np.int64]],
    trip_codes: np.ndarray[Any, np.dtype[np.int64]],
) -> np.ndarray[Any, np.dtype[np.int64]]:
    """One code per row for its (vehicle, trip) codes (a missing one, -1, included)."""
    return vehicle_codes * (int(trip_codes.max(initial=0)) + 2) + (trip_codes + 1)


def _run_starts(pairs: np.ndarray[Any, np.dtype[np.int64]]) -> np.ndarray[Any, np.dtype[np.int64]]:
    """The rows where a run of equal codes starts."""
    return np.flatnonzero(np.concatenate(([True], pairs[1:] != pairs[:-1])))


def _slices(pairs: np.ndarray[Any, np.dtype[np.int64]], cap: int) -> list[tuple[int, int]]:
    """A chunk's rows as consecutive ranges, each with the rows of at most `cap` trips: the
    whole chunk unless it has more (a time-sorted log of a large fleet), so that a job never
    holds many more trips open than its budget."""
    size = pairs.size
    if size == 0 or _run_starts(pairs).size <= cap:
        return [(0, size)]
    # previous[i]: the row before i with the same key (-1 if none); row i is the first of its
    # key in a range starting at `begin` when previous[i] < begin.
    order = np.argsort(pairs, kind="stable")
    same = pairs[order[1:]] == pairs[order[:-1]]
    previous = np.full(size, -1, dtype=np.int64)
    previous[order[1:][same]] = order[:-1][same]
    ranges = []
    begin = 0
    while begin < size:
        keys_so_far = np.cumsum(previous[begin:] < begin)
        end = begin + int(np.searchsorted(keys_so_far, cap, side="right"))
        ranges.append((begin, end))
        begin = end
    return ranges


#: Above this share of rows starting a new run of one trip, rows are looked up by sorting.
_RUN_LOOKUP_SHARE = 0.125


def _trip_rows(
    pairs: np.ndarray[Any, np.dtype[np.int64]],
    vehicle_codes: np.ndarray[Any, np.dtype[np.int64]],
    trip_codes: np.ndarray[Any, np.dtype[np.int64]],
    vehicles: pa.Array,
    trip_ids: pa.Array,
    resolve: Callable[[list[Key], list[int]], list[int]],
) -> np.ndarray[Any, np.dtype[np.int64]]:
    """Each row's trip index: `resolve` is asked once per chunk, with each distinct
    (vehicle_id, trip_id) of the chunk once and the row where it first comes; -1 where a key
    is missing. `pairs` are the rows' `_pair_codes`.

    Logs hold a trip's rows together, so the chunk is read as runs of equal keys (a few per
    chunk); rows of interleaved trips fall back to one sort of the chunk's keys."""
    size = vehicle_codes.size
    if size == 0:
        return np.empty(0, dtype=np.int64)
    starts = _run_starts(pairs)

    def lookup(rows: np.ndarray[Any, np.dtype[np.int64]]) -> np.ndarray[Any, np.dtype[np.int64]]:
        """The trips of these rows, whose keys are distinct."""
        vehicle, trip = vehicle_codes[rows], trip_codes[rows]
        known = (vehicle >= 0) & (trip >= 0)
        found = np.full(rows.size, -1, dtype=np.int64)
        if known.any():
            keys = zip(
                vehicles.take(pa.array(vehicle[known])).to_pylist(),
                trip_ids.take(pa.array(trip[known])).to_pylist(),
                strict=True,
            )
            found[known] = resolve(list(keys), rows[known].tolist())
        return found

    if starts.size <= _RUN_LOOKUP_SHARE * size:
        _, first_run, run_inverse = np.unique(pairs[starts], return_index=True, return_inverse=True)
        run_trips = lookup(starts[first_run])[run_inverse.reshape(-1)]
        return np.repeat(run_trips, np.diff(np.append(starts, size)))
    _, first, inverse = np.unique(pairs, return_index=True, return_inverse=True)
    trips: np.ndarray[Any, np.dtype[np.int64]] = lookup(first)[inverse.reshape(-1)]
    return trips


def _floats(batch: pa.RecordBatch, name: str) -> np.ndarray[Any, np.dtype[np.float64]]:
    column = pc.cast(batch.column(name), pa.float64())
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)


def _add_chunk(
    trips: _OpenTrips,
    columns: dict[str, np.ndarray[Any, np.dtype[np.float64]]],
    rows: np.ndarray[Any, np.dtype[np.int64]],
    keep: np.ndarray[Any, np.dtype[np.bool_]],
    source: str,
    run: _Run,
    strict: bool,
    first_line: int,
) -> None:
    """Add a chunk; a bad row fails its trip, whose rows are dropped before trying again."""
    lines = np.arange(rows.size) + first_line
    wanted = {
        "positions": ("x_follow_m", "v_follow_mps", "x_lead_m", "v_lead_mps", "length_m"),
        "gap_m": ("gap_m", "v_follow_mps", "v_lead_mps"),
        "ttc_s": ("ttc_s",),
    }[source]
    while True:
        every = bool(keep.all())
        selected = columns if every else {name: values[keep] for name, values in columns.items()}
        present = {name: selected[name] for name in wanted if name in selected}
        try:
            telemetry = Telemetry.from_columns(selected["t_s"], **present)
            trips.counter.add(
                telemetry,
                rows if every else rows[keep],
                density_veh_per_km=selected.get("density_veh_per_km"),
            )
            return
        except InvalidTelemetryError as exc:
            if exc.index is None:
                raise _JobFailedError(f"{exc.field}: {exc.reason}") from exc
            position = int(np.flatnonzero(keep)[exc.index])
            trip = int(rows[position])
            vehicle_id, trip_id = trips.key_of[trip]
            run.error(
                line=int(lines[position]),
                vehicle_id=vehicle_id,
                trip_id=trip_id,
                field=exc.field,
                reason=exc.reason,
            )
            if strict:
                raise _JobFailedError(
                    f"line {int(lines[position])}: {exc.field}: {exc.reason}"
                ) from exc
            trips.fail(trip)
            run.progress["trips_failed"] += 1
            keep = keep & (rows != trip)


#: A vehicle's new trips are applied in transactions of at most this many (one refit each),
#: or of as many as the job's memory budget holds, if fewer.
APPLY_GROUP_TRIPS = 1000


def _apply(
    sessions: sessionmaker[Session],
    tenant_id: int,
    space: StateSpace,
    store: TripStore,
    content_sha256: str,
    run: _Run,
    save_progress: Callable[[], None],
    group_trips: int,
) -> None:
    """Apply each vehicle's new trips, in transactions of up to `group_trips` trips with one
    refit each, renewing the lease between them. Trips are finished (resumed from the store)
    a group at a time, so memory holds one group's summaries."""
    counter = TripCounter(space)
    for vehicle_id, entries in itertools.groupby(store.suspended(), key=operator.itemgetter(0)):
        while group := list(itertools.islice(entries, group_trips)):
            summaries = counter.finish_many(counter.resume([record for _, _, record in group]))
            trips = [
                (trip_id, summary)
                for (_, trip_id, _), summary in zip(group, summaries, strict=True)
            ]
            _apply_group(sessions, tenant_id, space, vehicle_id, trips, content_sha256, run)
            save_progress()
        run.progress["vehicles_done"] += 1
        save_progress()


def _apply_group(
    sessions: sessionmaker[Session],
    tenant_id: int,
    space: StateSpace,
    vehicle_id: str,
    trips: list[tuple[str, TripSummary]],
    content_sha256: str,
    run: _Run,
) -> None:
    """Record a vehicle's trips that are new, add their counts and refit: one transaction."""
    with sessions.begin() as session:
        vehicle = lock_vehicle(session, tenant_id, vehicle_id, space)
        stored_space = space_from_json(vehicle.state_space)
        added: list[TransitionCounts] = []
        recorded = repositories.recorded_trip_ids(
            session, vehicle.id, [trip_id for trip_id, _ in trips]
        )
        new_trips = []
        now = utc_now()
        for trip_id, summary in trips:
            if trip_id in recorded:
                run.progress["trips_duplicate"] += 1
                continue
            if stored_space != summary.counts.space:
                run.error(
                    vehicle_id=vehicle_id,
                    trip_id=trip_id,
                    reason="the vehicle's counts are under another state space",
                )
                continue
            new_trips.append(
                {
                    "vehicle_pk": vehicle.id,
                    "trip_id": trip_id,
                    "content_sha256": hashlib.sha256(
                        f"batch:{content_sha256}:{vehicle_id}:{trip_id}".encode()
                    ).hexdigest(),
                    "summary": trip_summary_json(trip_id, summary, None),
                    "created_at": now,
                }
            )
            added.append(summary.counts)
            run.progress["trips_applied"] += 1
        repositories.insert_trips(session, new_trips)
        if added:
            add_counts(session, vehicle, TransitionCounts.total(added))
