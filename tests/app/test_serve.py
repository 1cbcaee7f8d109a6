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
from sqlalchemy import func, select

from app.db.engine import make_engine
from app.db.tables import ApiKey, Tenant
from tests.app.conftest import _free_port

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
