"""The service, but a batch file that holds `KILL_MARK` kills the process reading it (SIGKILL),
as a file that crashes a library or exhausts the memory would: for the crash-loop test."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from app.services import batch_counting, trip_logs
from tests.app.service_process import KILL_MARK

_read_chunks = trip_logs.read_chunks


def _read_chunks_or_die(path: Path, *args: Any, **kwargs: Any) -> Iterator[Any]:
    with path.open("rb") as file:
        if KILL_MARK in file.read(1 << 16):
            os.kill(os.getpid(), signal.SIGKILL)
    return _read_chunks(path, *args, **kwargs)


vars(batch_counting)["read_chunks"] = _read_chunks_or_die  # what count_file calls

from app.main import app  # noqa: E402  (the patch comes first)

__all__ = ["app"]
