"""The durable upload store: trip logs written to `batch_dir` before their job is queued.

An upload is streamed to `upload-<id>.part` (hashed on the way, flushed as it goes, fsynced),
renamed to `upload-<id>.upload` and only then handed to the job queue, so a 202 always means
the file is on disk. Nothing is held in memory beyond two write blocks.

The writer holds an exclusive `flock` on its file from its creation until the job is committed
(`StoredUpload.release`). A file nobody holds and no queued or running job names is an orphan:
the upload of a service that was killed mid-upload, or one whose job row never committed.
`sweep` deletes those, and the scratch files of jobs that are no longer live; a worker runs it
when it starts and while it is idle. Locks, not ages, tell a live upload from an orphan, so a
slow upload is never swept and an orphan does not wait out a timeout.

A full disk (ENOSPC, EDQUOT) is a 507 `InsufficientStorageError`; the partial file is deleted.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import hashlib
import logging
import os
import uuid
from collections.abc import AsyncIterator, Callable, Collection
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from app.config import Settings
from app.errors import (
    FieldIssue,
    InvalidInputError,
    PayloadTooLargeError,
    full_disk_is_insufficient_storage,
)

log = logging.getLogger("riskpricing.batches")

#: The upload is written in blocks of this size, by a thread, while the next block arrives.
_WRITE_BLOCK = 8 << 20
#: Every this many bytes written, the disk is asked (by another thread) to catch up, so that
#: the final fsync waits for the last stretch only, not the whole file.
_SYNC_EVERY = 64 << 20
_PREFIX = "upload-"
_PARTIAL = ".part"
_STORED = ".upload"
_SCRATCH = ".trips"
_RESUME = ".resume-"


@dataclass
class StoredUpload:
    """An upload on disk: where, how big, its hash, and the lock that keeps it from `sweep`
    until its job is committed (then `release`)."""

    path: Path
    size_bytes: int
    content_sha256: str
    _lock_fd: int | None = field(default=None, repr=False)

    def release(self) -> None:
        """Let go of the file (its job row is committed, or it was deleted)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None


def scratch_path(upload: Path) -> Path:
    """A new scratch file for a job attempt on this upload (`upload-<id>.upload.<n>.trips`)."""
    return upload.with_name(f"{upload.name}.{uuid.uuid4().hex}{_SCRATCH}")


def resume_path(upload: Path, attempt: int) -> Path:
    """Where attempt `attempt` at the job of this upload keeps its scratch file when it gives
    the job back (`upload-<id>.upload.resume-<attempt>.trips`)."""
    return upload.with_name(f"{upload.name}{_RESUME}{attempt:09d}{_SCRATCH}")


def resume_paths(upload: Path) -> list[Path]:
    """The files kept by the attempts that gave the job of this upload back, newest first."""
    kept = upload.parent.glob(f"{upload.name}{_RESUME}*{_SCRATCH}")
    return sorted(kept, key=lambda path: path.name, reverse=True)


def delete_scratch(upload: Path, *, but: Path | None = None) -> None:
    """Delete the scratch files of every attempt at the job of this upload (but `but`)."""
    for leftover in upload.parent.glob(f"{upload.name}.*{_SCRATCH}"):
        if leftover != but:
            leftover.unlink(missing_ok=True)


def delete_job_files(upload: Path) -> None:
    """Delete a job's upload and its scratch files (once its end is committed: a crash in
    between leaves files that no live job names, which the sweep deletes)."""
    upload.unlink(missing_ok=True)
    delete_scratch(upload)


def _create_locked(directory: Path) -> tuple[Path, int]:
    """A new, empty upload file, flock-ed. A sweep may take the lock between the creation and
    ours and delete the file; then the file we lock has no name, and we start again."""
    while True:
        path = directory / f"{_PREFIX}{uuid.uuid4().hex}{_PARTIAL}"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        fcntl.flock(fd, fcntl.LOCK_EX)
        if os.fstat(fd).st_nlink > 0:
            return path, fd
        os.close(fd)


class _UploadFile:
    """A new upload file: blocks are hashed and written in a worker thread (both release the
    GIL), and flushed to disk as it goes."""

    def __init__(self, file: BinaryIO) -> None:
        self.file = file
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
    only after they have finished with it. The caller must `release` the result once its
    job is committed.
    """
    with full_disk_is_insufficient_storage(
        "the batch directory is full: the upload was not stored; retry later"
    ):
        return await _store(chunks, settings)


async def _store(chunks: AsyncIterator[bytes], settings: Settings) -> StoredUpload:
    directory = Path(settings.batch_dir)
    directory.mkdir(parents=True, exist_ok=True)
    # In a thread: creating the file waits for its lock if a sweep happens to hold it.
    path, fd = await asyncio.to_thread(_create_locked, directory)
    try:
        lock_fd = os.dup(fd)  # the same open file: its lock outlives the writer's descriptor
    except BaseException:
        os.close(fd)
        path.unlink(missing_ok=True)
        raise
    upload = _UploadFile(os.fdopen(fd, "wb"))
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
                        f"the upload exceeds {settings.max_batch_bytes} bytes",
                        limit=settings.max_batch_bytes,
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
            with contextlib.suppress(OSError):  # a full disk may refuse the last flush
                upload.file.close()
        final = path.with_suffix(_STORED)
        path.rename(final)
        fsync_directory(directory)
    except BaseException:
        path.unlink(missing_ok=True)
        path.with_suffix(_STORED).unlink(missing_ok=True)
        os.close(lock_fd)
        raise
    stored = StoredUpload(final, size, upload.digest.hexdigest(), lock_fd)
    if size == 0:
        final.unlink(missing_ok=True)
        stored.release()
        raise InvalidInputError("body: the upload is empty", [FieldIssue("body", "empty")])
    return stored


def fsync_directory(directory: Path) -> None:
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


def _lock_unheld(path: Path) -> int | None:
    """A descriptor holding the file's lock, or None if a writer holds it (or it is gone)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return None
    except BaseException:
        os.close(fd)
        raise
    return fd


def sweep(directory: Path, live_uploads: Callable[[], Collection[str]]) -> int:
    """Delete the orphans of `directory`: upload files that no writer holds and no live job
    names, and scratch files of uploads that are not live. `live_uploads()` gives the file
    names of the queued and running jobs. Returns how many files were deleted.

    The upload files no live job names are locked (those a writer holds are left), then
    `live_uploads` is asked again, holding the locks to the end: a writer lets go of its file
    only after its job is committed, so a file locked here is either an orphan or named by a
    job by then; and a writer that creates a file meanwhile waits for its lock and, finding
    the file deleted, starts another."""
    if not directory.is_dir():
        return 0
    live = set(live_uploads())
    held: list[tuple[Path, int]] = []
    scratch: list[Path] = []
    try:
        for path in directory.glob(f"{_PREFIX}*"):
            if path.name.endswith(_SCRATCH):
                scratch.append(path)
            elif path.name.endswith((_PARTIAL, _STORED)) and path.name not in live:
                fd = _lock_unheld(path)
                if fd is not None:
                    held.append((path, fd))
        if held:
            live = set(live_uploads())
        orphans = [path for path, _ in held if path.name not in live] + [
            path for path in scratch if path.name.split(_STORED + ".", 1)[0] + _STORED not in live
        ]
        for path in orphans:
            path.unlink(missing_ok=True)
    finally:
        for _, fd in held:
            os.close(fd)
    if orphans:
        log.info("swept %d orphaned upload or scratch files from %s", len(orphans), directory)
    return len(orphans)
