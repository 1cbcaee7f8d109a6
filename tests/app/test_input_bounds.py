"""Inputs at and beyond the bounds: each is a 4xx problem that names the field and stores nothing.

Found in review: before the bounds each was a 500, wrapped int64 counts or stored infinity.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from app.config import Settings
from app.db.engine import make_engine
from app.schemas.common import MAX_COUNT
from models import MAX_DENSITY_VEH_PER_KM
from tests.app.conftest import TenantKey
from tests.app.trips import SPACE, simulated_trips

FRAMES = 30
T_S = [k * SPACE.frame_period_s for k in range(FRAMES)]


def _trip(trip_id: str, **extra: Any) -> dict[str, Any]:
    return {"trip_id": trip_id, "frames": {"t_s": T_S, "ttc_s": [None] * FRAMES}, **extra}


def _problem_fields(response: Any) -> list[str]:
    return [issue["field"] for issue in response.json()["errors"]]


def test_huge_trip_density_is_a_422(client: TestClient, tenant: TenantKey) -> None:
    # density_key() rounds 1e300 * 100 into an int64 array: OverflowError -> 500.
    response = client.post(
        "/v1/vehicles/rv-d1/trips",
        json=_trip("a", density_veh_per_km=1e300),
        headers=tenant.headers,
    )
    assert response.status_code == 422, response.text
    assert client.get("/v1/vehicles/rv-d1/profile", headers=tenant.headers).status_code == 404


def test_huge_state_count_density_is_a_422(client: TestClient, tenant: TenantKey) -> None:
    body = {"transitions": [{"from": 0, "to": 0, "count": 5}], "density_veh_per_km": 1e300}
    response = client.post("/v1/vehicles/rv-d2/state-counts", json=body, headers=tenant.headers)
    assert response.status_code == 422, response.text


def test_out_of_range_per_frame_density_is_not_silently_dropped(
    client: TestClient, tenant: TenantKey
) -> None:
    # np.rint(1e300 * 100).astype(int64) is INT64_MIN, i.e. "unknown density": in production
    # a 201 with the densities silently dropped (under -W error the cast warning makes it a 500).
    body = _trip("b")
    body["frames"]["density_veh_per_km"] = [1e300] * FRAMES
    response = client.post("/v1/vehicles/rv-d3/trips", json=body, headers=tenant.headers)
    assert response.status_code == 422, response.text
    assert "frames.density_veh_per_km" in _problem_fields(response)


@pytest.mark.parametrize(
    "body",
    [
        {"transitions": [{"from": 0, "to": 0, "count": 2**70}]},
        {"transition_counts": [[2**64] + [0] * 10] + [[0] * 11] * 10},
        {"transitions": [{"from": 0, "to": 0, "count": 1}], "n_trips": 2**70},
    ],
)
def test_counts_beyond_int64_are_a_422(
    client: TestClient, tenant: TenantKey, body: dict[str, Any]
) -> None:
    response = client.post("/v1/vehicles/rv-c1/state-counts", json=body, headers=tenant.headers)
    assert response.status_code == 422, response.text


def test_one_upload_cannot_brick_a_vehicle(client: TestClient, tenant: TenantKey) -> None:
    """A count of 2**63 - 1 once wrapped C[0, 0] negative at the next trip: counts are capped
    at 2**53 (exact in float64), and the largest accepted leaves the vehicle taking trips."""
    too_big = client.post(
        "/v1/vehicles/rv-c2/state-counts",
        json={"transitions": [{"from": 0, "to": 0, "count": 2**63 - 1}]},
        headers=tenant.headers,
    )
    assert too_big.status_code == 422, too_big.text
    assert [e["field"] for e in too_big.json()["errors"]] == ["transitions.0.count"]
    largest = client.post(
        "/v1/vehicles/rv-c2/state-counts",
        json={"transitions": [{"from": 0, "to": 0, "count": MAX_COUNT}]},
        headers=tenant.headers,
    )
    assert largest.status_code == 201, largest.text
    response = client.post("/v1/vehicles/rv-c2/trips", json=_trip("c"), headers=tenant.headers)
    assert response.status_code == 201, response.text
    trip_counts = response.json()["trip"]["transition_counts"]
    assert response.json()["profile"]["transition_counts"][0][0] == MAX_COUNT + trip_counts[0][0]


def test_a_vehicle_whose_totals_would_pass_2_62_is_refused_and_unchanged(
    client: TestClient, tenant: TenantKey
) -> None:
    """The guard in `vehicle_counts.add_counts`: totals stay at most 2**62, far from int64's
    wrap."""
    full = client.post(
        "/v1/vehicles/rv-full/state-counts",
        json={"transitions": [{"from": 0, "to": 0, "count": MAX_COUNT}] * 512},  # 2**62
        headers=tenant.headers,
    )
    assert full.status_code == 201, full.text
    assert full.json()["profile"]["transition_counts"][0][0] == 2**62
    for more in (
        {"transitions": [{"from": 0, "to": 0, "count": 1}]},
        {"transitions": [{"from": 1, "to": 0, "count": 1}]},  # the frame total passes too
    ):
        over = client.post("/v1/vehicles/rv-full/state-counts", json=more, headers=tenant.headers)
        assert over.status_code == 422, over.text
        assert over.json()["errors"][0]["field"] == "transition_counts"
        assert "2**62" in over.json()["detail"]
    profile = client.get("/v1/vehicles/rv-full/profile", headers=tenant.headers).json()
    assert profile["version"] == 1
    assert profile["transition_counts"] == full.json()["profile"]["transition_counts"]


@pytest.fixture
def priced_vehicle(client: TestClient, tenant: TenantKey) -> str:
    for body in simulated_trips(4, seed=21, p3=0.05):
        response = client.post("/v1/vehicles/rv-q/trips", json=body, headers=tenant.headers)
        assert response.status_code == 201, response.text
    return "rv-q"


@pytest.mark.parametrize(
    ("exposure", "severity", "pricing"),
    [
        # E[S] overflows: Decimal(inf).quantize -> InvalidOperation -> 500.
        ({"trips_per_year": 1e300}, {"mean": 1e300, "cv": 1}, {}),
        # Var[S] overflows: sd(S) = inf is dumped as null (SQLite stores 'Infinity',
        # PostgreSQL refuses the JSON -> 500).
        ({"trips_per_year": 1e200}, {"mean": 1e100, "cv": 1e100}, {}),
    ],
)
def test_quote_overflow_is_a_422_and_not_stored(
    client: TestClient,
    tenant: TenantKey,
    priced_vehicle: str,
    exposure: dict[str, Any],
    severity: dict[str, Any],
    pricing: dict[str, Any],
) -> None:
    body = {
        "vehicle_id": priced_vehicle,
        "currency": "EUR",
        "exposure": exposure,
        "severity": severity,
        "pricing": pricing,
    }
    response = client.post("/v1/quotes", json=body, headers=tenant.headers)
    assert response.status_code == 422, response.text[:300]
    listed = client.get(f"/v1/vehicles/{priced_vehicle}/quotes", headers=tenant.headers).json()
    assert listed["items"] == []


def test_override_errors_name_the_override(
    client: TestClient, tenant: TenantKey, priced_vehicle: str
) -> None:
    body = {
        "vehicle_id": priced_vehicle,
        "currency": "EUR",
        "exposure": {"trips_per_year": 100},
        "severity": {"mean": 1000},
        "overrides": {"alpha": 0.99},
    }
    response = client.post("/v1/quotes", json=body, headers=tenant.headers)
    assert response.status_code == 422
    # Reported as field "beta", pointer "/beta": neither exists in a quote request.
    assert all(field.startswith("overrides.") for field in _problem_fields(response))


@pytest.mark.parametrize(
    "path",
    [
        "/v1/quotes",
        "/v1/model/solve",
        "/v1/vehicles/rv-big/trips",
        "/v1/vehicles/rv-big/state-counts",
    ],
)
def test_chunked_body_over_the_limit_is_a_413_and_no_error(
    client: TestClient, tenant: TenantKey, path: str, caplog: pytest.LogCaptureFixture
) -> None:
    """The body limit answers 413 and ends the body as a disconnect; the route that was
    reading it stops without logging an error (it used to log an unhandled one)."""

    def chunks() -> Iterator[bytes]:
        yield b'{"vehicle_id": "x", "currency": "EUR", "pad": "'
        for _ in range(9 * 1024):  # the test app's limit is 8 MiB
            yield b"x" * 1024
        yield b'"}'

    with caplog.at_level(logging.INFO, logger="riskpricing"):
        response = client.post(
            path, content=chunks(), headers={**tenant.headers, "content-type": "application/json"}
        )
    assert response.status_code == 413, response.text
    assert [r.levelname for r in caplog.records if r.levelno >= logging.WARNING] == []
    assert any("client disconnected" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("entries", [513, 1024, 2049])
def test_sparse_entries_summing_past_the_total_bound_are_a_422_with_the_true_sum(
    client: TestClient, tenant: TenantKey, entries: int
) -> None:
    # Summed into int64 they wrapped: 1,024 entries of 2**53 showed -2**63, 2,049 were stored
    # as 2**53 (with only a warning). 512 of them are 2**62, a vehicle's largest total.
    body = {"transitions": [{"from": 0, "to": 0, "count": MAX_COUNT}] * entries}
    response = client.post("/v1/vehicles/rv-s1/state-counts", json=body, headers=tenant.headers)
    assert response.status_code == 422, response.text
    assert _problem_fields(response) == ["transitions[512].count"]
    assert str(513 * MAX_COUNT) in response.json()["detail"]
    assert client.get("/v1/vehicles/rv-s1/profile", headers=tenant.headers).status_code == 404


def test_counts_near_the_bound_fit_with_finite_intervals(
    client: TestClient, tenant: TenantKey
) -> None:
    # A = B = 2**53 errors and delays, M = 1000, N = 1: the interval's root-finder met NaN
    # (the difference of two log-likelihoods of 1e16) and the post was a 500.
    body = {
        "transitions": [
            {"from": 1, "to": 0, "count": MAX_COUNT},
            {"from": 1, "to": 1, "count": MAX_COUNT},
            {"from": 2, "to": 1, "count": 1000},
            {"from": 1, "to": 2, "count": 1},
        ]
    }
    response = client.post("/v1/vehicles/rv-s2/state-counts", json=body, headers=tenant.headers)
    assert response.status_code == 201, response.text
    profile = response.json()["profile"]
    for name in ("alpha", "beta"):
        interval = profile[f"{name}_ci95"]
        assert interval["low"] <= profile[name] <= interval["high"]
    assert profile["fit"]["g_statistic"] is not None


def test_a_trip_of_many_distinct_densities_stores_at_most_cap_over_bin_keys(
    client: TestClient, tenant: TenantKey, settings: Settings
) -> None:
    # Each frame's own density on the 0.01 veh/km grid: 6,000 keys stored (and decoded and
    # re-encoded at every later post); binned, at most 1,000 / 0.5 + 1.
    frames = 6_000
    body = {
        "trip_id": "many-densities",
        "frames": {
            "t_s": [k * SPACE.frame_period_s for k in range(frames)],
            "ttc_s": [None] * frames,
            "density_veh_per_km": [1000.0 * k / (frames - 1) for k in range(frames)],
        },
    }
    response = client.post("/v1/vehicles/rv-dk/trips", json=body, headers=tenant.headers)
    assert response.status_code == 201, response.text
    engine = make_engine(settings.database_url)
    try:
        with engine.connect() as connection:
            stored = connection.execute(
                text("SELECT counts FROM vehicles WHERE vehicle_id = 'rv-dk'")
            ).scalar_one()
    finally:
        engine.dispose()
    keys = (json.loads(stored) if isinstance(stored, str) else stored)["state0"]["density_keys"]
    bound = round(MAX_DENSITY_VEH_PER_KM / settings.density_bin_veh_per_km) + 1
    assert len(keys) == bound


@pytest.mark.parametrize("density", [1000.01, 5000.0])
def test_a_density_above_1000_veh_per_km_is_a_422_naming_the_field(
    client: TestClient, tenant: TenantKey, density: float
) -> None:
    trip = client.post(
        "/v1/vehicles/rv-dc/trips",
        json=_trip("a", density_veh_per_km=density),
        headers=tenant.headers,
    )
    assert trip.status_code == 422, trip.text
    assert _problem_fields(trip) == ["density_veh_per_km"]
    body = _trip("b")
    body["frames"]["density_veh_per_km"] = [density] * FRAMES
    per_frame = client.post("/v1/vehicles/rv-dc/trips", json=body, headers=tenant.headers)
    assert per_frame.status_code == 422, per_frame.text
    assert "frames.density_veh_per_km" in _problem_fields(per_frame)
