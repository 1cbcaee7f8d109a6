"""How late a worker's event loop runs: a sleeper that wakes every 10 ms and keeps its worst
lateness.

Every request of a worker runs on its one event loop, so work that holds the loop (a parse, a
solve) delays every other request by as long. The service promises that no accepted request
holds it for more than 50 ms (docs/service.md, Settings and limits); this is how that is
measured. The monitor runs in every worker; its worst lateness is readable only where
`RISKPRICING_EXPOSE_LOOP_LAG` is set (the tests do), at `GET /_test/loop-lag`, which reports it
and starts a new measurement.
"""

from __future__ import annotations

import asyncio
import contextlib


class LoopLagMonitor:
    """The worst lateness of a `period_s` sleeper since the last `take_worst`."""

    def __init__(self, period_s: float = 0.01) -> None:
        self.period_s = period_s
        self._worst_s = 0.0
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._watch(), name="loop-lag-monitor")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def take_worst(self) -> float:
        """The worst lateness in seconds since the last call, and start again."""
        worst, self._worst_s = self._worst_s, 0.0
        return worst

    async def _watch(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + self.period_s
            await asyncio.sleep(self.period_s)
            self._worst_s = max(self._worst_s, loop.time() - due)
