"""A stopping process ends within its grace period, whatever its requests are doing.

uvicorn stops on SIGTERM (or SIGINT) gracefully: it stops accepting, then waits for the
requests in flight, without limit. A request that does not finish (a client trickling its body
until its read timeout; work that holds the event loop, which no cancellation reaches) would
keep the process alive past what an orchestrator allows. So the first such signal also starts
a deadline: `RISKPRICING_SHUTDOWN_GRACE_S` later a thread ends the process with `os._exit`,
whatever is still running. Nothing is lost that a graceful stop would have kept: a request
still in flight then never committed (each request's writes are one transaction), and a batch
job's lease lets another worker take it over.

The handler is installed over uvicorn's own once the app starts (uvicorn installs its handlers
before it starts the app) and calls it, so the graceful stop runs as before. Python runs a
signal handler between bytecodes of the main thread: a thread of C code that held the main
thread for longer (a parse of a bounded input) delays the deadline's start by as long.
"""

from __future__ import annotations

import logging
import os
import signal
import threading
from types import FrameType
from typing import Any

log = logging.getLogger("riskpricing")

#: The process's exit status when the deadline ends it (graceful stops exit 0).
EXIT_AFTER_GRACE = 70  # EX_SOFTWARE

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class ExitDeadline:
    """Installed on the main thread: the first stop signal starts a `grace_s` deadline."""

    def __init__(self, grace_s: float) -> None:
        self.grace_s = grace_s
        self._previous: dict[int, Any] = {}
        self._started = threading.Event()

    def install(self) -> bool:
        """Chain the stop signals' handlers; False (and nothing done) off the main thread,
        where signals cannot be handled (an app run by a test client, say)."""
        if threading.current_thread() is not threading.main_thread():
            return False
        self._previous = {sig: signal.signal(sig, self._on_stop) for sig in STOP_SIGNALS}
        return True

    def uninstall(self) -> None:
        """Put the previous handlers back (the app has stopped)."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _on_stop(self, signum: int, frame: FrameType | None) -> None:
        if not self._started.is_set():
            self._started.set()
            threading.Thread(
                target=self._exit_after_grace, name="exit-deadline", daemon=True
            ).start()
        previous = self._previous.get(signum)
        if callable(previous):
            previous(signum, frame)

    def _exit_after_grace(self) -> None:
        threading.Event().wait(self.grace_s)
        log.warning("still stopping %.1f s after the stop signal: ending the process", self.grace_s)
        logging.shutdown()
        os._exit(EXIT_AFTER_GRACE)
