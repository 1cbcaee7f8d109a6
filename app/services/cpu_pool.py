"""Request work too large for the event loop runs in a process of its own.

A worker answers every request on one event loop, so a request's own work holds all the
others while it runs. A thread does not help with the work that matters here: a parser (orjson,
pydantic, pyarrow) holds the GIL for the whole of its call, so a 57 MB body validated in a
thread still stalls the loop for as long. Work whose size the client chooses is therefore
measured first: up to `inline_bytes` of input it runs inline (a few milliseconds: the common
trip, the hot quote path, pay nothing), beyond it in this pool's process.

The pool is one process per service worker by default (`RISKPRICING_CPU_PROCESSES`), spawned at
the first large request, not at start-up (an idle service pays none of its memory), and reused
after: its first call pays the imports (about a second). Functions sent to it take a body
(a temporary file written as the body streams, never joined in memory) and give a small result
(counts, not frames; a calibration's figures, not its rows). Most are pure; one that needs the
database to go with its body (a calibration reads the profiles of its claims' vehicles) reads
it through `database_sessions`, in a read transaction of its own, and writes nothing: the
worker stores the result. Their errors come back as the same exceptions (`app.errors` and
`models.errors` pickle whole), so a 422 from the pool is the 422 the inline path gives. A
process that dies (killed, out of memory) fails the requests it held with `BrokenProcessPool`
and is replaced for the next.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import hashlib
import multiprocessing
import os
import tempfile
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import BinaryIO, Concatenate, ParamSpec, TypeVar

from sqlalchemy.orm import Session, sessionmaker

from app.db.engine import make_engine, make_session_factory
from app.errors import full_disk_is_insufficient_storage

P = ParamSpec("P")
R = TypeVar("R")


@dataclass(frozen=True)
class SpooledBody:
    """A request body as it was read: in memory up to the pool's inline size (`data`), else in
    a temporary file (`path`) that the pool's process reads. `CpuPool.spooled` removes it."""

    data: bytes | None
    path: str | None
    size: int


class CpuPool:
    """Runs `fn(body, ...)` inline for small bodies, in a spawned process for large ones."""

    def __init__(self, *, processes: int, inline_bytes: int) -> None:
        self.processes = processes
        self.inline_bytes = inline_bytes
        self._executor: ProcessPoolExecutor | None = None

    @contextlib.asynccontextmanager
    async def spooled(
        self, chunks: AsyncIterator[bytes], *, digest: hashlib._Hash | None = None
    ) -> AsyncIterator[SpooledBody]:
        """The body of `chunks` (a request's stream), hashed into `digest` as it arrives.

        Up to `inline_bytes` it is kept in memory; past that, what came so far and every later
        chunk go to a file as they arrive. Never joined into one large string: one `join` of a
        38 MB body held the loop for 60 ms, and the pool's own pipe (pickled arguments) for 100.
        """
        pieces: list[bytes] = []
        size = 0
        handover: BinaryIO | None = None
        path: str | None = None
        try:
            async for chunk in chunks:
                size += len(chunk)
                if digest is not None:
                    digest.update(chunk)
                if handover is not None:
                    _write(handover, chunk)
                    continue
                pieces.append(chunk)
                if size > self.inline_bytes:
                    # The system's temporary directory: the child reads it back at once, from
                    # the page cache.
                    descriptor, path = tempfile.mkstemp(prefix="riskpricing-body-")
                    handover = os.fdopen(descriptor, "wb")
                    for piece in pieces:
                        _write(handover, piece)
                    pieces = []
            if handover is not None:
                handover.close()
                yield SpooledBody(None, path, size)
            else:
                yield SpooledBody(b"".join(pieces), None, size)
        finally:
            if handover is not None:
                handover.close()
            if path is not None:
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(path)

    async def run(
        self,
        fn: Callable[Concatenate[bytes, P], R],
        body: SpooledBody,
        *args: P.args,
        **kwargs: P.kwargs,
    ) -> R:
        """`fn(body, *args, **kwargs)`: inline for a body in memory, else awaited from the
        pool's process, which reads the body's file."""
        if body.data is not None:
            return fn(body.data, *args, **kwargs)
        return await self.run_in_process(fn, body, *args, **kwargs)

    async def run_in_process(
        self,
        fn: Callable[Concatenate[bytes, P], R],
        body: SpooledBody,
        *args: P.args,
        **kwargs: P.kwargs,
    ) -> R:
        """`fn(body, *args, **kwargs)` awaited from the pool's process whatever the body's size,
        for work that costs more than its body says (a calibration's fit): a body in memory
        goes to it whole (at most `inline_bytes`), a file by its name."""
        if body.data is not None:
            return await self.call(fn, body.data, *args, **kwargs)
        assert body.path is not None
        found: R = await self.call(_call_on_file, fn, body.path, args, kwargs)
        return found

    async def call(self, fn: Callable[P, R], *args: P.args, **kwargs: P.kwargs) -> R:
        """`fn(*args, **kwargs)` awaited from the pool's process, for work whose arguments and
        result are small (they are pickled on the way, by the executor's own thread, not the
        loop) but whose computation is not: a calibration's or a fleet prior's fit."""
        executor = self._executor_now()
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(executor, functools.partial(fn, *args, **kwargs))
        except BrokenProcessPool:
            if self._executor is executor:  # the next request gets a new process
                self._executor = None
                executor.shutdown(wait=False, cancel_futures=True)
            raise

    def _executor_now(self) -> ProcessPoolExecutor:
        if self._executor is None:
            # Spawned, not forked: the service's threads (the WAL checkpointer, the thread
            # pool) and its open database connections must not be copied into the child.
            self._executor = ProcessPoolExecutor(
                self.processes,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_yield_to_the_loop,
            )
        return self._executor

    def close(self) -> None:
        """Stop the process and wait for it (at shutdown, once no request is left to wait on
        it; work still queued is cancelled)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None


@functools.cache
def database_sessions(database_url: str, sqlite_busy_timeout_s: float) -> sessionmaker[Session]:
    """Read sessions on the service's database for work in the pool's process, made once per
    process (a spawned process inherits none of the worker's connections)."""
    return make_session_factory(
        make_engine(database_url, sqlite_busy_timeout_s=sqlite_busy_timeout_s)
    )


def _write(handover: BinaryIO, chunk: bytes) -> None:
    with full_disk_is_insufficient_storage(
        "no room to hold the request body for counting; nothing was stored, retry later"
    ):
        handover.write(chunk)


def _yield_to_the_loop() -> None:
    """Lower the process's priority: where the cores are busy, the workers' event loops (the
    other requests) run first, and the large request waits."""
    os.nice(5)


def _call_on_file(
    fn: Callable[..., R], path: str, args: tuple[object, ...], kwargs: dict[str, object]
) -> R:
    with open(path, "rb") as handover:
        body = handover.read()
    return fn(body, *args, **kwargs)
