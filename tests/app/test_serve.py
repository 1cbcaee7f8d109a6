"""`riskpricing serve --workers N` on a new database: every worker starts, one tenant is made.

Each worker process runs the start-up (migrations, then the first-tenant bootstrap) at the same
moment; both must happen exactly once whatever the number of processes.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select

from app.db.engine import make_engine
from app.db.tables import ApiKey, Tenant
from tests.app.conftest import _free_port, wait_until_healthy

WORKERS = 4


def test_several_workers_on_a_new_database_start_and_bootstrap_one_tenant(
    new_database_url: str, tmp_path: Path
) -> None:
    port = _free_port()
    env = {key: value for key, value in os.environ.items() if not key.startswith("RISKPRICING_")}
    env |= {
        "RISKPRICING_DATABASE_URL": new_database_url,
        "RISKPRICING_BATCH_DIR": str(tmp_path / "spool"),
    }
    command = [str(Path(sys.executable).parent / "riskpricing"), "serve", "--port", str(port)]
    server = subprocess.Popen(
        [*command, "--workers", str(WORKERS)],
        cwd=tmp_path,
        env=env,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    try:
        assert server.stderr is not None
        deadline = time.monotonic() + 120
        while sum("Application startup complete" in line for line in lines) < WORKERS:
            line = server.stderr.readline()
            assert line, f"the service stopped while starting:\n{''.join(lines)}"
            lines.append(line)
            assert time.monotonic() < deadline, "".join(lines)
        assert httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=5).status_code == 200
        assert server.poll() is None
    finally:
        server.terminate()
        lines.append(server.communicate(timeout=60)[1])  # and closes the pipe
    output = "".join(lines)
    assert "Traceback" not in output, output
    assert output.count("created tenant 'default'") == 1, output
    engine = make_engine(new_database_url)
    try:
        with engine.connect() as connection:
            assert connection.scalar(select(func.count()).select_from(Tenant)) == 1
            assert connection.scalar(select(func.count()).select_from(ApiKey)) == 1
    finally:
        engine.dispose()


def _idle_resident_mb(command: list[str], tmp_path: Path, name: str) -> float:
    """VmRSS of a single-worker service started by `command` (its port appended) on a new
    SQLite database and an empty numba cache, 2 s after it first answers /healthz."""
    port = _free_port()
    env = {key: value for key, value in os.environ.items() if not key.startswith("RISKPRICING_")}
    env |= {
        "RISKPRICING_DATABASE_URL": f"sqlite:///{tmp_path / name}.db",
        "RISKPRICING_BATCH_DIR": str(tmp_path / f"{name}-spool"),
        "NUMBA_CACHE_DIR": str(tmp_path / f"{name}-numba-cache"),
    }
    server = subprocess.Popen(
        [*command, str(port)], cwd=tmp_path, env=env, stderr=subprocess.DEVNULL
    )
    try:
        wait_until_healthy(f"http://127.0.0.1:{port}", server, timeout_s=300)
        time.sleep(2)
        status = Path(f"/proc/{server.pid}/status").read_text()
        kib = next(int(line.split()[1]) for line in status.splitlines() if line.startswith("VmRSS"))
        return kib / 1024
    finally:
        server.terminate()
        server.wait(timeout=60)


@pytest.mark.long
def test_a_first_start_loads_the_kernels_that_a_child_compiled(tmp_path: Path) -> None:
    """`riskpricing serve` has a child process compile the kernels into numba's cache, which
    the worker then loads: a process that compiles them keeps LLVM's memory (about 60 MB),
    so a first start (a new clone, an empty cache) idled at 319 to 344 MB against 255 to 286
    from a filled cache."""
    bin_dir = Path(sys.executable).parent
    served = _idle_resident_mb(
        [str(bin_dir / "riskpricing"), "serve", "--port"], tmp_path, "served"
    )
    compiled_in_place = _idle_resident_mb(
        [sys.executable, "-m", "uvicorn", "app.main:app", "--port"], tmp_path, "in-place"
    )
    assert served <= 330, served
    assert served < compiled_in_place - 30, (served, compiled_in_place)
