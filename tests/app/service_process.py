"""The service as a real uvicorn process, for tests that kill, stop or starve it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from tests.app.conftest import ROOT, _free_port

#: A batch file holding this kills the process that reads it, in `tests.app.crashing_service`.
KILL_MARK = b"kill-the-worker"


class ServiceProcess:
    """`uvicorn app.main:app` on a port of its own, with the batch worker and `settings`
    (RISKPRICING_* names without the prefix), in `workers` worker processes (one unless set
    before it starts). Started, killed and started again on the same port, database and batch
    directory."""

    def __init__(
        self, database_url: str, batch_dir: Path, asgi_app: str = "app.main:app", **settings: str
    ) -> None:
        self.asgi_app = asgi_app
        self.workers = 1
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.batch_dir = batch_dir
        self.env = {
            **{
                key: value
                for key, value in os.environ.items()
                if not key.startswith("RISKPRICING_")
            },
            "RISKPRICING_DATABASE_URL": database_url,
            "RISKPRICING_BATCH_DIR": str(batch_dir),
            "RISKPRICING_BOOTSTRAP_API_KEY": "unused-bootstrap-key-0123456789abcdef",
            **{f"RISKPRICING_{name.upper()}": value for name, value in settings.items()},
        }
        self.process: subprocess.Popen[bytes] | None = None

    def start(self) -> float:
        """Start it and wait until it answers; the time (monotonic) it first did."""
        self.launch()
        return self.wait_up()

    def wait_up(self) -> float:
        """Wait until it answers; the time (monotonic) it first did."""
        assert self.process is not None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/healthz", timeout=1).status_code == 200:
                    return time.monotonic()
            except httpx.HTTPError:
                if self.process.poll() is not None:
                    break
                time.sleep(0.05)
        self.kill()
        raise RuntimeError("uvicorn did not start")

    def launch(self) -> None:
        """Start it, without waiting for it to answer."""
        assert self.process is None
        self.process = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "uvicorn",
                self.asgi_app,
                "--port",
                str(self.port),
                "--log-level",
                "warning",
                *(["--workers", str(self.workers)] if self.workers > 1 else []),
            ],
            cwd=ROOT,
            env=self.env,
        )

    def wait_exit(self, timeout_s: float) -> int:
        """Wait for the process to end by itself; its return code (-9: SIGKILL)."""
        assert self.process is not None
        code = self.process.wait(timeout=timeout_s)
        self.process = None
        return code

    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def kill(self) -> None:
        """SIGKILL: no shutdown at all."""
        self._end(signal.SIGKILL)

    def terminate(self) -> None:
        """SIGTERM: uvicorn's graceful shutdown."""
        self._end(signal.SIGTERM)

    def _end(self, how: signal.Signals) -> None:
        if self.process is None:
            return
        self.process.send_signal(how)
        self.process.wait(timeout=60)
        self.process = None
