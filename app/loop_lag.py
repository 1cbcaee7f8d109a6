"""How late a worker's event loop runs: a sleeper that wakes every 10 ms and keeps its worst
lateness.

Every request of a worker runs on its one event loop, so work that holds the loop (a parse, a
solve) delays every other request by as long. The service promises that no accepted request
holds it for more than 50 ms (docs/service.md, Settings and limits); this is how that is
measured. The monitor runs in every worker; its worst lateness is readable only where
`RISKPRICING_EXPOSE_LOOP_LAG` is set (the tests do), at `GET /_test/loop-lag`, which reports it
and starts a new measurement.

A late wake-up is the process's doing (the loop's thread running something else, or waiting
for the GIL that another thread holds) or the machine's: on cores that other processes
oversubscribe, the thread waits to be scheduled at all (a loaded two-core machine kept the
loop's thread waiting 180 ms in a 100 ms window while it used 18 ms of CPU). Where Linux says
how long the thread has waited for a core (`/proc/thread-self/schedstat`, its second figure),
each lateness is also kept net of that wait: `Lateness.held_s`, what the process held the loop
for. Elsewhere the two are the same.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from dataclasses import dataclass

_SCHEDSTAT = "/proc/thread-self/schedstat"


@dataclass(frozen=True, slots=True)
class Lateness:
    """The worst lateness of a wake-up, and the worst of them net of the time the loop's thread
    waited for a core meanwhile (s)."""

    late_s: float
    held_s: float


class LoopLagMonitor:
    """The worst lateness of a `period_s` sleeper since the last `take_worst`."""

    def __init__(self, period_s: float = 0.01) -> None:
        self.period_s = period_s
        self._worst_s = 0.0
        self._worst_held_s = 0.0
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._watch(), name="loop-lag-monitor")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def take_worst(self) -> Lateness:
        """The worst lateness since the last call, and start again."""
        worst = Lateness(self._worst_s, self._worst_held_s)
        self._worst_s = self._worst_held_s = 0.0
        return worst

    async def _watch(self) -> None:
        loop = asyncio.get_running_loop()
        waited = _CoreWait()
        try:
            while True:
                due = loop.time() + self.period_s
                before = waited.seconds()
                await asyncio.sleep(self.period_s)
                late = loop.time() - due
                self._worst_s = max(self._worst_s, late)
                self._worst_held_s = max(self._worst_held_s, late - (waited.seconds() - before))
        finally:
            waited.close()


class _CoreWait:
    """How long the calling thread (the loop's: it is opened there) has waited for a core,
    in seconds; 0 where the system does not say."""

    def __init__(self) -> None:
        try:
            self._fd: int | None = os.open(_SCHEDSTAT, os.O_RDONLY)
        except OSError:
            self._fd = None

    def seconds(self) -> float:
        if self._fd is None:
            return 0.0
        return int(os.pread(self._fd, 128, 0).split()[1]) / 1e9

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
