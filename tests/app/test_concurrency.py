"""Parallel posts for one vehicle lose no counts, on a real server, on both databases."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import httpx

from tests.app.conftest import LiveServer, new_tenant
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
