"""What `riskpricing upload` shows while it works: bars on a terminal, plain lines elsewhere.

A terminal gets rich's live bars, redrawn in place. Any other output (a pipe, a file, a CI
log) gets plain lines, one per step and never a carriage return or an escape code: a line
when the upload or the job reaches another tenth, when the job changes status, and otherwise
at most one every `heartbeat_s` while its numbers move. A long job thus writes a few dozen
lines an hour to a log, not one per poll.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TextIO

from rich.console import Console
from rich.progress import BarColumn, Progress, TaskID, TaskProgressColumn, TextColumn

HEARTBEAT_S = 30.0
"""A line at least this far apart from the last, in plain mode, while the numbers move."""


class UploadProgress(Protocol):
    """Where the client reports the upload's bytes, the job's progress and its notes."""

    def upload(self, sent_bytes: int, size_bytes: int) -> None:
        """The upload has sent `sent_bytes` (fewer than before: it started again)."""

    def job(self, status: str, bytes_read: int, size_bytes: int, detail: str) -> None:
        """The job's status and how far it has read its upload."""

    def note(self, message: str) -> None:
        """A line of its own (a retry, the job's id), kept above any bar."""

    def close(self) -> None:
        """Stop drawing, the bars left at their last state; once or more."""


def progress_for(out: TextIO, *, clock: Callable[[], float]) -> UploadProgress:
    """Bars when `out` is an interactive terminal, plain lines when it is anything else.

    The terminal is `out.isatty()`, never an environment variable alone: FORCE_COLOR makes
    rich draw bars into a pipe, which is the very thing to avoid.
    """
    try:
        terminal = out.isatty()
    except ValueError:  # a closed file
        terminal = False
    if terminal:
        console = Console(file=out, highlight=False)
        if console.is_interactive:  # not TERM=dumb, not TTY_COMPATIBLE=0
            return BarProgress(console)
    return LineProgress(out, clock=clock)


def _megabytes(sent_bytes: int, size_bytes: int) -> str:
    return f"{sent_bytes / 1e6:,.1f}/{size_bytes / 1e6:,.1f} MB"


class BarProgress:
    """rich's live bars: one for the upload, one for the job (labelled with its status)."""

    def __init__(self, console: Console) -> None:
        self._console = console
        self._bars = Progress(
            TextColumn("{task.description:<10}"),
            BarColumn(),
            TaskProgressColumn(),
            TextColumn("{task.fields[detail]}"),
            console=console,
        )
        self._upload: TaskID | None = None
        self._job: TaskID | None = None
        self._bars.start()

    def upload(self, sent_bytes: int, size_bytes: int) -> None:
        detail = _megabytes(sent_bytes, size_bytes)
        if self._upload is None:
            self._upload = self._bars.add_task("uploading", total=size_bytes, detail=detail)
        self._bars.update(self._upload, completed=sent_bytes, detail=detail)

    def job(self, status: str, bytes_read: int, size_bytes: int, detail: str) -> None:
        if self._job is None:
            self._job = self._bars.add_task(status, total=size_bytes, detail=detail)
        self._bars.update(
            self._job, description=status, completed=bytes_read, total=size_bytes, detail=detail
        )

    def note(self, message: str) -> None:
        self._console.print(message, markup=False, highlight=False, soft_wrap=True)

    def close(self) -> None:
        self._bars.stop()


@dataclass
class _Shown:
    """The last line of one bar written in plain mode."""

    label: str
    tenth: int
    detail: str
    at_s: float


class LineProgress:
    """One plain line per step (see the module's docstring), `label  share  detail`."""

    def __init__(
        self, out: TextIO, *, clock: Callable[[], float], heartbeat_s: float = HEARTBEAT_S
    ) -> None:
        self._out = out
        self._clock = clock
        self._heartbeat_s = heartbeat_s
        self._shown: dict[str, _Shown] = {}
        self._sent_bytes = 0

    def upload(self, sent_bytes: int, size_bytes: int) -> None:
        if sent_bytes < self._sent_bytes:
            self._shown.pop("upload", None)  # started again: its tenths are shown again
        self._sent_bytes = sent_bytes
        detail = _megabytes(sent_bytes, size_bytes)
        self._line("upload", "uploading", sent_bytes, size_bytes, detail)

    def job(self, status: str, bytes_read: int, size_bytes: int, detail: str) -> None:
        self._line("job", status, bytes_read, size_bytes, detail)

    def note(self, message: str) -> None:
        self._write(message)

    def close(self) -> None:
        self._out.flush()

    def _line(self, bar: str, label: str, done: int, total: int, detail: str) -> None:
        share = min(1.0, done / total) if total > 0 else 1.0
        tenth = int(share * 10)
        now = self._clock()
        last = self._shown.get(bar)
        if last is not None and label == last.label and tenth <= last.tenth:
            quiet = detail == last.detail or now - last.at_s < self._heartbeat_s
            if quiet:
                return
        self._shown[bar] = _Shown(label, tenth, detail, now)
        self._write(f"{label:<10} {share:4.0%}  {detail}")

    def _write(self, line: str) -> None:
        self._out.write(line + "\n")
        self._out.flush()
