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
