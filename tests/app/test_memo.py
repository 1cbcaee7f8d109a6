"""The memos of values that never change: computed once, errors never stored, least recently
used out first, all of a process's together within a budget of bytes that they honestly count."""

from __future__ import annotations

import gc
import tracemalloc
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.schemas.priors import BetaParameters
from app.services import memo
from app.services.memo import Memo, deep_size, memoised
from tests.app.conftest import TenantKey
from tests.app.trips import simulated_trips

KIB = 1024


@pytest.fixture
def budget() -> Iterator[None]:
    """Each test sets its own budget; the process's is put back after it."""
    before = memo.usage()[2]
    yield
    memo.set_budget(before)


def test_a_value_is_computed_once_and_an_error_is_not_stored(budget: None) -> None:
    memo.set_budget(64 * KIB)
    values: Memo[str, int] = Memo("lengths")
    calls: list[str] = []

    def compute(key: str) -> int:
        calls.append(key)
        return len(key)

    assert values.get("abc", lambda: compute("abc")) == 3
    assert values.get("abc", lambda: compute("abc")) == 3
    assert calls == ["abc"]

    def fail() -> int:
        raise LookupError("gone")

    with pytest.raises(LookupError):
        values.get("x", fail)
    assert values.get("x", lambda: compute("x")) == 1
    assert calls == ["abc", "x"]


def test_a_value_not_found_is_not_stored_and_one_found_later_is(budget: None) -> None:
    memo.set_budget(64 * KIB)
    rows: Memo[int, str] = Memo("rows")
    stored: dict[int, str] = {}
    reads: list[int] = []

    def read(pk: int) -> str | None:
        reads.append(pk)
        return stored.get(pk)

    assert rows.found(7, lambda: read(7)) is None
    assert memo.usage()[0] == 0
    stored[7] = "seven"
    assert rows.found(7, lambda: read(7)) == "seven"
    assert rows.found(7, lambda: read(7)) == "seven"
    assert reads == [7, 7]
    assert memo.usage()[0] == 1


def test_memos_share_the_budget_and_the_least_recently_used_entry_of_any_goes_first(
    budget: None,
) -> None:
    first: Memo[int, bytes] = Memo("first")
    second: Memo[int, bytes] = Memo("second")
    blob = bytes(10 * KIB)
    entry = deep_size(("first", 1)) + deep_size(blob)
    memo.set_budget(2 * entry + entry // 2)  # room for two entries, not three
    first.get(1, lambda: blob)
    second.get(1, lambda: blob)
    first.get(1, lambda: b"recomputed")  # used again: second's entry is now the oldest
    first.get(2, lambda: blob)
    assert memo.usage()[0] == 2
    assert first.get(1, lambda: b"recomputed") is blob
    assert second.get(1, lambda: b"recomputed") == b"recomputed"  # evicted, computed again
    _, held, allowed = memo.usage()
    assert held <= allowed


def test_a_value_larger_than_the_budget_is_returned_and_not_stored(budget: None) -> None:
    memo.set_budget(4 * KIB)
    values: Memo[str, bytes] = Memo("large")
    assert len(values.get("big", lambda: bytes(8 * KIB))) == 8 * KIB
    assert memo.usage()[:2] == (0, 0)
    memo.set_budget(0)  # RISKPRICING_CACHE_MB=0: nothing is kept
    assert values.get("small", lambda: b"x") == b"x"
    assert memo.usage()[:2] == (0, 0)


def test_a_memoised_function_is_called_once_per_arguments_and_takes_no_keywords(
    budget: None,
) -> None:
    calls: list[tuple[int, int]] = []

    @memoised
    def add(a: int, b: int) -> int:
        calls.append((a, b))
        return a + b

    assert [add(1, 2), add(1, 2), add(2, 1)] == [3, 3, 3]
    assert calls == [(1, 2), (2, 1)]
    with pytest.raises(TypeError, match="positional"):
        add(1, b=2)


def _traced(make: Any) -> tuple[Any, int]:
    """What `make()` builds and the bytes its allocations still hold once it is built."""
    gc.collect()
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        value = make()
        gc.collect()
        return value, tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize(
    "make",
    [
        pytest.param(lambda: np.zeros((300, 300)), id="an array's buffer"),
        pytest.param(
            lambda: {f"density-{i}": [float(i) + 0.5, (i, str(i))] for i in range(5_000)},
            id="nested containers",
        ),
        pytest.param(
            lambda: [BetaParameters(a=1.5 + i, b=2.5 + i) for i in range(5_000)],
            id="pydantic models",
        ),
    ],
)
def test_deep_size_counts_what_the_value_holds(make: Any) -> None:
    value, traced = _traced(make)
    assert 0.9 * traced <= deep_size(value) <= 1.5 * traced


def test_an_object_shared_within_a_value_is_counted_once() -> None:
    array = np.zeros(10_000)
    assert deep_size([array, array]) < deep_size([array, np.zeros(10_000)])


def test_priced_quotes_hold_no_more_memory_than_the_budget(
    client: TestClient, tenant: TenantKey, budget: None
) -> None:
    """Quotes with a hundred traffic items each keep about 54 KB in the memos (a quarter MiB
    while their figures were kept as objects); the memos were bounded by entries (16,384 of
    them), so 20,000 such quotes took gigabytes."""
    for body in simulated_trips(3, seed=5, p3=0.05):
        posted = client.post(
            "/v1/vehicles/busy/trips",
            json={**body, "density_veh_per_km": 20.0},
            headers=tenant.headers,
        )
        assert posted.status_code == 201, posted.text

    def quote(index: int) -> int:
        traffic = [
            {"share": 0.01, "density_veh_per_km": 1 + ((index * 100 + item) % 997) / 2}
            for item in range(100)
        ]
        body = {
            "vehicle_id": "busy",
            "currency": "EUR",
            "exposure": {"trips_per_year": 1000},
            "severity": {"mean": 4500, "cv": 1.2},
            "traffic": traffic,
        }
        answer = client.post("/v1/quotes", json=body, headers=tenant.headers)
        assert answer.status_code == 201, answer.text
        return answer.status_code

    quote(0)  # what every quote loads once
    allowed = 1024 * KIB
    memo.set_budget(allowed)
    _, traced = _traced(lambda: [quote(index) for index in range(1, 31)])
    entries, held, _ = memo.usage()
    assert 0 < held <= allowed
    assert traced <= allowed + 1024 * KIB, (entries, held, traced)
