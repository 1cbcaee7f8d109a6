"""The ids the service issues: prefix, 12 hex digits of Unix milliseconds, 20 random."""

from __future__ import annotations

import re
import time

from fastapi.testclient import TestClient

from app.services.quotes import QUOTE_ID_PATTERN
from app.services.resource_ids import id_pattern, new_id
from tests.app.conftest import TenantKey
from tests.app.test_quotes import QUOTE
from tests.app.trips import simulated_trips


def test_an_id_carries_the_time_it_was_issued_and_matches_its_pattern() -> None:
    before = time.time_ns() // 1_000_000
    issued = new_id("q_")
    after = time.time_ns() // 1_000_000
    assert re.fullmatch(id_pattern("q_"), issued)
    assert before <= int(issued[2:14], 16) <= after
    assert not re.fullmatch(id_pattern("q_"), "x_" + issued[2:])


def test_ids_issued_in_later_milliseconds_sort_later_and_never_repeat() -> None:
    issued = []
    for _ in range(5):
        issued.append(new_id("b_"))
        time.sleep(0.002)
    assert issued == sorted(issued)
    many = {new_id("b_") for _ in range(20_000)}
    assert len(many) == 20_000  # 80 random bits within each millisecond


def test_quotes_issued_one_after_another_have_ids_in_issue_order(
    client: TestClient, tenant: TenantKey
) -> None:
    trip = simulated_trips(1, seed=3)[0]
    posted = client.post("/v1/vehicles/car-ids/trips", json=trip, headers=tenant.headers)
    assert posted.status_code == 201, posted.text
    ids = []
    for _ in range(3):
        quoted = client.post(
            "/v1/quotes", json={**QUOTE, "vehicle_id": "car-ids"}, headers=tenant.headers
        )
        assert quoted.status_code == 201, quoted.text
        ids.append(quoted.json()["quote_id"])
        time.sleep(0.002)
    assert all(re.fullmatch(QUOTE_ID_PATTERN, quote_id) for quote_id in ids)
    assert ids == sorted(ids)
