"""The service's SQLite log is checkpointed by a thread of its own, not inside its commits."""

from __future__ import annotations

import logging
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, text

from app.db.engine import SAFETY_NET_CHECKPOINT_PAGES, make_engine
from app.db.wal_checkpoints import WalCheckpointer
from tests.app.conftest import TenantKey
from tests.app.trips import simulated_trips


def _write_pages(engine: Engine, rows: int) -> None:
    """About `rows` / 2 pages of 4 KiB, in 20 commits."""
    with engine.begin() as connection:
        connection.execute(text("CREATE TABLE IF NOT EXISTS filler (body TEXT)"))
    for _ in range(20):
        with engine.begin() as connection:
            connection.execute(
                text("INSERT INTO filler VALUES (:body)"),
                [{"body": "x" * 2000} for _ in range(rows // 20)],
            )


def _log_file_frames(path: Path) -> int:
    """How many frames the database's log file holds (read without checkpointing)."""
    size = path.with_name(path.name + "-wal").stat().st_size
    return max(0, (size - 32) // (4096 + 24))


def test_a_background_checkpointed_engine_checkpoints_only_past_its_safety_net(
    tmp_path: Path,
) -> None:
    background = make_engine(f"sqlite:///{tmp_path / 'background.db'}", background_checkpoints=True)
    plain = make_engine(f"sqlite:///{tmp_path / 'plain.db'}")
    try:
        with background.connect() as connection:
            assert (
                connection.exec_driver_sql("PRAGMA wal_autocheckpoint").scalar()
                == SAFETY_NET_CHECKPOINT_PAGES
            )
        with plain.connect() as connection:
            assert connection.exec_driver_sql("PRAGMA wal_autocheckpoint").scalar() == 1000
        for engine in (background, plain):
            _write_pages(engine, 6000)  # about 3,000 pages: three times the default's limit
        # Under the safety net's 10,000 pages: never checkpointed.
        assert _log_file_frames(tmp_path / "background.db") > 2500
        assert _log_file_frames(tmp_path / "plain.db") < 1500  # restarted after each
    finally:
        background.dispose()
        plain.dispose()


def test_the_checkpointer_copies_the_log_back_and_stops_after_a_last_checkpoint(
    tmp_path: Path,
) -> None:
    path = tmp_path / "checkpointed.db"
    engine = make_engine(f"sqlite:///{path}", background_checkpoints=True)
    checkpointer = WalCheckpointer.for_engine(engine)
    assert checkpointer is not None
    checkpointer.interval_s = 0.02
    try:
        checkpointer.start()
        _write_pages(engine, 6000)
        deadline = time.monotonic() + 10
        while (checkpointer.last is None or checkpointer.last[1] == 0) and (
            time.monotonic() < deadline
        ):
            time.sleep(0.01)
        busy, frames, copied = checkpointer.last or (1, 0, 0)
        assert (busy, frames > 0) == (0, True)
        assert copied == frames  # no reader held any back
    finally:
        checkpointer.stop()
        engine.dispose()
    assert not checkpointer._thread.is_alive()


def test_only_a_sqlite_file_has_a_log_to_checkpoint() -> None:
    memory = make_engine("sqlite://")
    postgres = make_engine("postgresql://postgres@127.0.0.1:5432/test")
    try:
        assert WalCheckpointer.for_engine(memory) is None
        assert WalCheckpointer.for_engine(postgres) is None  # made, never connected
    finally:
        memory.dispose()
        postgres.dispose()


def test_a_running_service_on_sqlite_checkpoints_in_the_background(
    client: TestClient, tenant: TenantKey, database_url: str
) -> None:
    checkpointer = client.app.state.wal_checkpoints  # type: ignore[attr-defined]
    if not database_url.startswith("sqlite"):
        assert checkpointer is None
        return
    posted = client.post(
        "/v1/vehicles/car-wal/trips", json=simulated_trips(1, seed=4)[0], headers=tenant.headers
    )
    assert posted.status_code == 201, posted.text
    seen = checkpointer.checkpoints
    deadline = time.monotonic() + 10
    while checkpointer.checkpoints < seen + 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert checkpointer.checkpoints >= seen + 2  # ran, not answered busy


def test_a_checkpointer_that_cannot_open_its_database_keeps_trying_and_stops(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    checkpointer = WalCheckpointer(str(tmp_path / "missing" / "x.db"), interval_s=0.01)
    checkpointer.start()
    with caplog.at_level(logging.WARNING, logger="app.db.wal_checkpoints"):
        deadline = time.monotonic() + 10
        while not caplog.records and time.monotonic() < deadline:
            time.sleep(0.01)
        assert checkpointer._thread.is_alive()
        checkpointer.stop()
    assert not checkpointer._thread.is_alive()
    assert checkpointer.checkpoints == 0
    assert "WAL checkpoint" in caplog.records[0].getMessage()
