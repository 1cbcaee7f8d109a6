"""No accepted request holds a worker's event loop: the heaviest ones run while the loop is
watched from inside (`app.loop_lag`, a 10 ms sleeper: never late by 50 ms) and from outside
(`/healthz` polled against the one worker: every answer within 100 ms), on SQLite and
PostgreSQL.

One worker, so that a blocked loop shows: with two, the other would answer the probe.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import orjson
import pytest

from tests.app.conftest import new_tenant
from tests.app.service_process import ServiceProcess
from tests.app.test_state_counts import SPARSE

#: The service's promise (docs/service.md): the loop is never late by more, and /healthz
#: answers within its bound throughout.
LOOP_LAG_BOUND_MS = 50.0
HEALTHZ_BOUND_S = 0.100


@pytest.fixture
def service(database_url: str, tmp_path: Path) -> Iterator[ServiceProcess]:
    process = ServiceProcess(
        database_url, tmp_path / "batches", run_batch_worker="false", expose_loop_lag="true"
    )
    process.start()
    try:
        yield process
    finally:
        process.terminate()


class HealthProbe:
    """Polls /healthz every 20 ms in a thread, keeping the slowest answer's time."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.slowest_s = 0.0
        self.answers = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._poll, daemon=True)

    def __enter__(self) -> HealthProbe:
        self._thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self._stop.set()
        self._thread.join(timeout=10)

    def _poll(self) -> None:
        with httpx.Client(base_url=self.url, timeout=10) as client:
            while not self._stop.is_set():
                started = time.perf_counter()
                assert client.get("/healthz").status_code == 200
                self.slowest_s = max(self.slowest_s, time.perf_counter() - started)
                self.answers += 1
                self._stop.wait(0.02)


def worst_loop_lag_ms(client: httpx.Client) -> float:
    lag: float = client.get("/_test/loop-lag").json()["worst_lag_ms"]
    return lag


def test_the_largest_trip_is_counted_off_the_loop(
    service: ServiceProcess, database_url: str
) -> None:
    n_frames = 2_000_000  # the default RISKPRICING_MAX_FRAMES_PER_TRIP
    body = orjson.dumps(
        {
            "trip_id": "the-longest-drive",
            "density_veh_per_km": 20,
            "frames": {
                "t_s": [i / 15 for i in range(n_frames)],
                "ttc_s": [None if i % 7 == 0 else 1.0 + (i % 40) / 10 for i in range(n_frames)],
            },
        }
    )
    tenant = new_tenant(database_url)
    headers = {**tenant.headers, "Content-Type": "application/json"}
    with httpx.Client(base_url=service.url, timeout=120) as client:
        # A worker's first trip compiles the route's SQL statements once (tens of ms): the
        # bound is for a worker that has served one, whatever its size.
        first = {"trip_id": "warm-up", "frames": {"t_s": [0, 0.1], "ttc_s": [None, 2.0]}}
        assert client.post("/v1/vehicles/VIN-0/trips", json=first, headers=headers).is_success
        worst_loop_lag_ms(client)  # start-up's own lateness does not count
        with HealthProbe(service.url) as probe:
            answer = client.post("/v1/vehicles/VIN-LONG/trips", content=body, headers=headers)
        lag_ms = worst_loop_lag_ms(client)
    assert answer.status_code == 201, answer.text
    assert answer.json()["trip"]["n_frames"] == n_frames
    assert probe.answers > 0
    assert lag_ms < LOOP_LAG_BOUND_MS
    assert probe.slowest_s < HEALTHZ_BOUND_S


def test_a_large_state_count_upload_is_summed_off_the_loop(
    service: ServiceProcess, database_url: str
) -> None:
    """200,000 sparse entries (7 MB): on the loop their validation took about 0.6 s. (The
    largest body the limit accepts, 64 MB, is the same path for longer; it is not sent here to
    keep the suite short.)"""
    entries = SPARSE["transitions"] * (200_000 // len(SPARSE["transitions"]))
    body = orjson.dumps({**SPARSE, "transitions": entries, "upload_id": "big-upload"})
    tenant = new_tenant(database_url)
    headers = {**tenant.headers, "Content-Type": "application/json"}
    with httpx.Client(base_url=service.url, timeout=120) as client:
        warm = client.post("/v1/vehicles/VIN-0/state-counts", json=SPARSE, headers=headers)
        assert warm.is_success, warm.text
        worst_loop_lag_ms(client)
        with HealthProbe(service.url) as probe:
            answer = client.post("/v1/vehicles/VIN-BIG/state-counts", content=body, headers=headers)
        lag_ms = worst_loop_lag_ms(client)
    assert answer.status_code == 201, answer.text
    assert probe.answers > 0
    assert lag_ms < LOOP_LAG_BOUND_MS
    assert probe.slowest_s < HEALTHZ_BOUND_S
