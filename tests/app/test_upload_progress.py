"""The upload's progress: bars on a terminal only, elsewhere a plain line per step."""

from __future__ import annotations

import io
import re

import pytest

from app.upload_progress import BarProgress, LineProgress, progress_for

LINE = re.compile(r"^(uploading|queued|running|succeeded|failed) +\d{1,3}%  \S.*$")


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


@pytest.fixture
def plain_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """No variable that tells rich what the terminal is: it looks at the file alone."""
    for name in ("FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE", "NO_COLOR", "JUPYTER"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("TERM", "xterm-256color")


def test_only_a_terminal_gets_bars(
    plain_environment: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    clock = Clock()
    assert isinstance(progress_for(io.StringIO(), clock=clock), LineProgress)
    # FORCE_COLOR makes rich draw into a pipe: the choice rests on the file, not on it.
    monkeypatch.setenv("FORCE_COLOR", "1")
    assert isinstance(progress_for(io.StringIO(), clock=clock), LineProgress)
    monkeypatch.delenv("FORCE_COLOR")
    bars = progress_for(Terminal(), clock=clock)
    try:
        assert isinstance(bars, BarProgress)
    finally:
        bars.close()
    monkeypatch.setenv("TERM", "dumb")  # a terminal that cannot redraw a line
    assert isinstance(progress_for(Terminal(), clock=clock), LineProgress)


def test_an_upload_is_a_line_per_tenth_whatever_the_number_of_chunks() -> None:
    out, clock = io.StringIO(), Clock()
    progress = LineProgress(out, clock=clock)
    size = 10_000_000
    for sent in range(0, size + 1, size // 1000):
        progress.upload(sent, size)
    lines = out.getvalue().splitlines()
    assert [line.split()[1] for line in lines] == [f"{10 * n}%" for n in range(11)]
    assert lines[-1] == "uploading  100%  10.0/10.0 MB"
    assert all(LINE.match(line) for line in lines)
    assert "\r" not in out.getvalue()


def test_an_upload_sent_again_shows_its_tenths_again() -> None:
    out, clock = io.StringIO(), Clock()
    progress = LineProgress(out, clock=clock)
    for sent in (0, 50, 60, 0, 50, 100):
        progress.upload(sent, 100)
    shares = [line.split()[1] for line in out.getvalue().splitlines()]
    assert shares == ["0%", "50%", "60%", "0%", "50%", "100%"]


def test_a_slow_job_gets_a_line_per_heartbeat_while_its_numbers_move() -> None:
    out, clock = io.StringIO(), Clock()
    progress = LineProgress(out, clock=clock, heartbeat_s=30.0)
    for poll in range(100):  # 1,000 s within its first tenth, a poll every 10 s
        clock.now_s = 10.0 * poll
        progress.job("running", poll, 10_000, f"{poll * 1000:,} rows, 0 errors")
    lines = out.getvalue().splitlines()
    # At 0 s and then each 30 s: 0, 30, ..., 990.
    assert len(lines) == 34
    quiet_before = len(lines)
    for poll in range(100, 200):  # nothing moves: nothing is written
        clock.now_s = 10.0 * poll
        progress.job("running", 99, 10_000, "99,000 rows, 0 errors")
    assert len(out.getvalue().splitlines()) == quiet_before


def test_a_change_of_status_is_a_line_of_its_own() -> None:
    out, clock = io.StringIO(), Clock()
    progress = LineProgress(out, clock=clock)
    progress.job("queued", 0, 100, "0 rows, 0 errors")
    progress.job("queued", 0, 100, "0 rows, 0 errors")
    progress.job("running", 0, 100, "0 rows, 0 errors")
    progress.job("succeeded", 100, 100, "12 rows, 0 errors")
    assert out.getvalue().splitlines() == [
        "queued       0%  0 rows, 0 errors",
        "running      0%  0 rows, 0 errors",
        "succeeded  100%  12 rows, 0 errors",
    ]


def test_bars_redraw_in_place_and_end_on_a_new_line(plain_environment: None) -> None:
    out = Terminal()
    progress = progress_for(out, clock=Clock())
    progress.upload(50, 100)
    progress.note("job b_1 created")
    progress.job("running", 10, 100, "12 rows, 0 errors")
    progress.close()
    progress.close()  # closing twice is allowed
    text = out.getvalue()
    assert "━" in text
    assert "\r" in text  # redrawn in place
    assert "job b_1 created" in text
    assert "12 rows, 0 errors" in text
    assert re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", text).endswith("\n")
