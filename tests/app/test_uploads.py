"""The durable upload store: pipelined writes, limits, cancellation, orphans swept."""

from __future__ import annotations

import asyncio
import hashlib
import os
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from pathlib import Path

import pytest

from app.config import Settings
from app.errors import PayloadTooLargeError
from app.services import uploads
from app.services.uploads import store_upload
from tests.app.conftest import ROOT


async def pieces(data: bytes, size: int) -> AsyncIterator[bytes]:
    for start in range(0, len(data), size):
        yield data[start : start + size]


def test_an_upload_in_many_blocks_is_stored_whole_and_synced_as_it_goes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(uploads, "_WRITE_BLOCK", 1000)
    monkeypatch.setattr(uploads, "_SYNC_EVERY", 5000)
    synced = []
    real_sync = uploads._UploadFile.sync

    def counted_sync(self: uploads._UploadFile) -> None:
        synced.append(self)
        real_sync(self)

    monkeypatch.setattr(uploads._UploadFile, "sync", counted_sync)
    data = os.urandom(123_457)
    stored = asyncio.run(store_upload(pieces(data, 777), Settings(batch_dir=str(tmp_path))))
    assert stored.path.read_bytes() == data
    assert stored.size_bytes == len(data)
    assert stored.content_sha256 == hashlib.sha256(data).hexdigest()
    assert synced  # flushed along the way, not only at the end
    assert [p.name for p in tmp_path.iterdir()] == [stored.path.name]


def test_an_upload_over_the_limit_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(uploads, "_WRITE_BLOCK", 1000)
    limits = Settings(batch_dir=str(tmp_path), max_batch_bytes=20_000)
    with pytest.raises(PayloadTooLargeError):
        asyncio.run(store_upload(pieces(os.urandom(50_000), 999), limits))
    assert list(tmp_path.iterdir()) == []


def test_a_cancelled_upload_waits_for_its_writer_and_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Cancelled while a block is being written: the thread must finish with an open file."""
    monkeypatch.setattr(uploads, "_WRITE_BLOCK", 1000)
    outcomes: list[str] = []
    real_write = uploads._UploadFile.write

    def slow_write(self: uploads._UploadFile, block: bytearray) -> bool:
        time.sleep(0.2)
        try:
            result = real_write(self, block)
        except ValueError as exc:  # "write to closed file"
            outcomes.append(f"failed: {exc}")
            raise
        outcomes.append("written")
        return result

    monkeypatch.setattr(uploads._UploadFile, "write", slow_write)

    async def main() -> None:
        task = asyncio.ensure_future(
            store_upload(pieces(os.urandom(10_000), 500), Settings(batch_dir=str(tmp_path)))
        )
        await asyncio.sleep(0.05)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task

    asyncio.run(main())
    assert outcomes == ["written"]
    assert list(tmp_path.iterdir()) == []


def test_a_stored_upload_is_held_until_released_and_then_swept_unless_its_job_is_live(
    tmp_path: Path,
) -> None:
    settings = Settings(batch_dir=str(tmp_path))
    live = asyncio.run(store_upload(pieces(b"a,b\n1,2\n", 3), settings))
    orphan = asyncio.run(store_upload(pieces(b"c,d\n3,4\n", 3), settings))
    scratch_of_live = uploads.scratch_path(live.path)
    scratch_of_orphan = uploads.scratch_path(orphan.path)
    scratch_of_live.write_bytes(b"")
    scratch_of_orphan.write_bytes(b"")
    asked: list[bool] = []

    def live_uploads() -> list[str]:
        asked.append(True)
        return [live.path.name]

    # Both are held by their writers (their jobs not committed yet): nothing is swept.
    assert uploads.sweep(tmp_path, live_uploads) == 1  # the orphan's scratch file only
    assert live.path.exists()
    assert orphan.path.exists()
    assert not scratch_of_orphan.exists()
    live.release()
    orphan.release()
    assert uploads.sweep(tmp_path, live_uploads) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [live.path.name, scratch_of_live.name]
    )
    assert asked == [True, True, True]  # once, and again with the released orphan locked


def test_a_partial_upload_left_by_a_dead_writer_is_swept(tmp_path: Path) -> None:
    """A process killed mid-upload leaves its `.part` file; its lock died with it."""
    script = (
        "import asyncio, os, sys\n"
        "from app.config import Settings\n"
        "from app.services.uploads import store_upload\n"
        "async def body():\n"
        "    yield b'x' * 1000\n"
        "    os._exit(0)  # dies mid-upload, as a SIGKILL would leave it\n"
        f"asyncio.run(store_upload(body(), Settings(batch_dir={str(tmp_path)!r})))\n"
    )
    subprocess.run([sys.executable, "-c", script], check=True, cwd=ROOT)
    [partial] = list(tmp_path.iterdir())
    assert partial.suffix == ".part"
    assert uploads.sweep(tmp_path, list) == 1
    assert list(tmp_path.iterdir()) == []
