"""Parallel posts for one vehicle lose no counts, on a real server, on both databases; on
SQLite with two workers, a large post does not hold the write lock from the other posts."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import orjson

from app.db.migrate import upgrade_to_head
from tests.app.conftest import LiveServer, new_tenant
from tests.app.service_process import ServiceProcess
from tests.app.trips import simulated_trips


def test_parallel_trips_for_one_vehicle_all_count(live_server: LiveServer) -> None:
    tenant = new_tenant(live_server.database_url)
    bodies = simulated_trips(24, seed=31)

    def post(body: dict[str, object]) -> int:
        with httpx.Client(base_url=live_server.url, headers=tenant.headers, timeout=60) as http:
            return http.post("/v1/vehicles/busy-car/trips", json=body).status_code

    with ThreadPoolExecutor(max_workers=12) as pool:
        statuses = list(pool.map(post, bodies + bodies[:6]))  # six retries in the mix
    assert statuses.count(201) == 24
    assert statuses.count(200) == 6
    with httpx.Client(base_url=live_server.url, headers=tenant.headers) as http:
        profile = http.get("/v1/vehicles/busy-car/profile").json()
        history = http.get("/v1/vehicles/busy-car/profiles", params={"limit": 200}).json()
    expected_frames = sum(len(body["frames"]["t_s"]) for body in bodies)
    assert profile["n_trips"] == 24
    assert profile["n_frames"] == expected_frames
    assert profile["version"] == 24
    assert sorted(p["version"] for p in history["items"]) == list(range(1, 25))


def test_parallel_state_counts_with_one_idempotency_key_count_once(live_server: LiveServer) -> None:
    tenant = new_tenant(live_server.database_url)
    body = {
        "config": {},
        "transitions": [
            {"from": 0, "to": 0, "count": 10},
            {"from": 0, "to": 1, "count": 1},
            {"from": 1, "to": 0, "count": 1},
        ],
    }

    def post(_: int) -> int:
        headers = {**tenant.headers, "Idempotency-Key": "same-upload"}
        with httpx.Client(base_url=live_server.url, headers=headers, timeout=60) as http:
            return http.post("/v1/vehicles/idem-car/state-counts", json=body).status_code

    with ThreadPoolExecutor(max_workers=8) as pool:
        statuses = list(pool.map(post, range(8)))
    # Each is the stored answer, or a 409 "being processed, retry" while the first commits.
    assert set(statuses) <= {201, 409}
    assert 201 in statuses
    with httpx.Client(base_url=live_server.url, headers=tenant.headers) as http:
        profile = http.get("/v1/vehicles/idem-car/profile").json()
    assert profile["transition_counts"][0][0] == 10
    assert profile["version"] == 1


QUOTE = {
    "vehicle_id": "quoted-car",
    "currency": "EUR",
    "exposure": {"driving_hours_per_year": 400},
    "severity": {"mean": 4500, "cv": 1.2},
}


def test_parallel_quotes_are_each_stored_once(live_server: LiveServer) -> None:
    """Concurrent quotes share transactions (group commit); each is answered and stored."""
    tenant = new_tenant(live_server.database_url)
    with httpx.Client(base_url=live_server.url, headers=tenant.headers, timeout=60) as http:
        for body in simulated_trips(2, seed=32, p3=0.05):
            http.post("/v1/vehicles/quoted-car/trips", json=body).raise_for_status()

    def quote(key: str | None) -> tuple[int, str]:
        headers = {**tenant.headers, **({"Idempotency-Key": key} if key else {})}
        with httpx.Client(base_url=live_server.url, headers=headers, timeout=60) as http:
            response = http.post("/v1/quotes", json=QUOTE)
            return response.status_code, response.json().get("quote_id", "")

    keys = [None] * 40 + ["same-quote"] * 8
    with ThreadPoolExecutor(max_workers=16) as pool:
        answers = list(pool.map(quote, keys))
    plain, keyed = answers[:40], answers[40:]
    assert [status for status, _ in plain] == [201] * 40
    assert len({quote_id for _, quote_id in plain}) == 40
    # One quote for the key: every answer is it, or a 409 while the first is in flight.
    assert {status for status, _ in keyed} <= {201, 409}
    keyed_ids = {quote_id for status, quote_id in keyed if status == 201}
    assert len(keyed_ids) == 1
    with httpx.Client(base_url=live_server.url, headers=tenant.headers) as http:
        listed = http.get("/v1/vehicles/quoted-car/quotes", params={"limit": 200}).json()
    stored = {item["quote_id"] for item in listed["items"]}
    assert stored == {quote_id for _, quote_id in plain} | keyed_ids


#: How long a small trip post may take while a large one is decoded and counted: far above
#: what one takes (tens of milliseconds), far below the seconds a held write lock made them
#: wait.
SMALL_POST_BOUND_S = 2.0


def test_a_large_trip_does_not_hold_the_write_lock_from_the_other_workers(tmp_path: Path) -> None:
    """SQLite has one write lock for every worker. Authenticating and decoding a body once ran
    inside the writing transaction (BEGIN IMMEDIATE, from the key's lookup to the commit): a
    trip of 600,000 frames as rows held the lock through its decode, and every small post of
    either worker waited about 4 s for it. Keys are looked up in a read session and bodies
    decoded before the writing unit opens, so the small posts (each looking its key up: the
    key cache is off) answer as fast as ever while the large one is counted."""
    url = f"sqlite:///{tmp_path / 'two-workers.db'}"
    upgrade_to_head(url)  # before two workers start, which would each migrate a new file
    service = ServiceProcess(
        url,
        tmp_path / "batches",
        run_batch_worker="false",
        migrate_on_start="false",
        auth_cache_ttl_s="0",
    )
    service.workers = 2
    service.start()
    try:
        large, small = new_tenant(url), [new_tenant(url) for _ in range(2)]
        n_frames = 600_000  # as rows, which are validated one by one (seconds)
        frames = [
            {"t_s": i / 15, "ttc_s": None if i % 7 == 0 else 1.0 + (i % 40) / 10}
            for i in range(n_frames)
        ]
        body = orjson.dumps(
            {"trip_id": "the-long-drive", "density_veh_per_km": 20, "frames": frames}
        )
        large_done = threading.Event()
        large_status: list[int] = []

        def post_large() -> None:
            headers = {**large.headers, "Content-Type": "application/json"}
            try:
                with httpx.Client(base_url=service.url, timeout=120) as http:
                    answer = http.post("/v1/vehicles/LONG/trips", content=body, headers=headers)
                    large_status.append(answer.status_code)
            finally:
                large_done.set()

        def post_small(client_index: int) -> list[float]:
            """Small trips, one after another, until the large one is answered."""
            took: list[float] = []
            tenant = small[client_index]
            with httpx.Client(base_url=service.url, headers=tenant.headers, timeout=120) as http:
                while not large_done.is_set():
                    trip = {
                        "trip_id": f"short-{client_index}-{len(took)}",
                        "frames": {"t_s": [0, 0.1, 0.2], "ttc_s": [None, 2.0, 1.5]},
                    }
                    started = time.perf_counter()
                    answer = http.post(f"/v1/vehicles/SHORT-{client_index}/trips", json=trip)
                    took.append(time.perf_counter() - started)
                    assert answer.status_code == 201, answer.text
                    large_done.wait(0.05)  # a steady trickle, not a load test
            return took

        with ThreadPoolExecutor(max_workers=1 + len(small)) as pool:
            large_post = pool.submit(post_large)
            timings = list(pool.map(post_small, range(len(small))))
            large_post.result()
    finally:
        service.terminate()
    assert large_status == [201]
    every = [seconds for client in timings for seconds in client]
    assert max(every) < SMALL_POST_BOUND_S, sorted(every)[-5:]
    assert len(every) >= 20  # they ran throughout the large one's decode and count
