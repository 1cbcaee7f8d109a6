"""SIGTERM ends the process within its grace period even with a request that will not finish;
without one in flight it stops gracefully, as before."""

from __future__ import annotations

import signal
import socket
import time
from pathlib import Path

from app.exit_deadline import EXIT_AFTER_GRACE
from tests.app.conftest import TenantKey
from tests.app.service_process import ServiceProcess


def test_a_request_in_flight_past_the_grace_period_does_not_keep_the_process(
    database_url: str, tmp_path: Path, tenant: TenantKey
) -> None:
    """A body that never arrives (its read timeout an hour away) holds a graceful stop for as
    long; the deadline ends the process after the 1 s grace instead."""
    service = ServiceProcess(
        database_url,
        tmp_path / "batches",
        run_batch_worker="false",
        shutdown_grace_s="1",
        body_read_timeout_s="3600",
    )
    service.start()
    assert service.process is not None
    with socket.create_connection(("127.0.0.1", service.port), timeout=30) as connection:
        connection.sendall(
            b"POST /v1/model/solve HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
            + f"Authorization: Bearer {tenant.key}\r\n".encode()
            + b"Content-Length: 1000\r\n\r\n{"
        )
        time.sleep(0.5)  # the route is reading the body
        stopped_at = time.monotonic()
        service.process.send_signal(signal.SIGTERM)
        status = service.process.wait(timeout=60)
        waited_s = time.monotonic() - stopped_at
    service.process = None
    assert status == EXIT_AFTER_GRACE
    assert waited_s < 30  # the grace (1 s) and the exit, not the body's hour


def test_an_idle_service_stops_gracefully(database_url: str, tmp_path: Path) -> None:
    """Its graceful stop as uvicorn ends it: once stopped, it raises the signal it got again
    with the default handler, so the status is that of SIGTERM, not the deadline's."""
    service = ServiceProcess(
        database_url, tmp_path / "batches", run_batch_worker="false", shutdown_grace_s="30"
    )
    service.start()
    assert service.process is not None
    service.process.send_signal(signal.SIGTERM)
    assert service.process.wait(timeout=60) == -signal.SIGTERM
    service.process = None
