"""Calibrations to claims: fitted from JSON or CSV rows on the quotes' basis, stored,
versioned, one active; quotes take kappa and severity from it."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator
from types import SimpleNamespace
from typing import Any, cast

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.config import Settings
from app.main import create_app
from app.schemas.calibrations import (
    MAX_EXCLUDED_VEHICLES_LISTED,
    MAX_UNKNOWN_VEHICLES_LISTED,
    CalibrationOut,
)
from app.services.calibration_fit import calibration_balance
from models import Calibration as ModelCalibration
from models import calibrate
from tests.app.conftest import TenantKey
from tests.app.test_priors import MANUAL, fleet_counts, post_fleet
from tests.app.test_quotes import QUOTE

KAPPA = 0.5


def claim_rows(client: TestClient, tenant: TenantKey, n_vehicles: int) -> list[dict[str, Any]]:
    """Two yearly rows per vehicle, claims Poisson(kappa trips h0) at the vehicles' MLE h0."""
    rng = np.random.default_rng(5)
    rows = []
    for index in range(n_vehicles):
        profile = client.get(f"/v1/vehicles/v-{index}/profile", headers=tenant.headers).json()
        for year in (2024, 2025):
            trips = float(rng.integers(200, 2000))
            claims = int(rng.poisson(KAPPA * trips * profile["h0"]))
            rows.append(
                {
                    "vehicle_id": f"v-{index}",
                    "period_start": f"{year}-01-01",
                    "period_end": f"{year}-12-31",
                    "exposure_trips": trips,
                    "claim_count": claims,
                    "claim_amounts": [float(a) for a in rng.gamma(2.0, 1500.0, size=claims)],
                }
            )
    return rows


@pytest.fixture
def fleet(client: TestClient, tenant: TenantKey) -> list[dict[str, Any]]:
    post_fleet(client, tenant, fleet_counts(30, seed=3))
    return claim_rows(client, tenant, 30)


def expected(client: TestClient, tenant: TenantKey, rows: list[dict[str, Any]]) -> Any:
    h0 = {
        row["vehicle_id"]: client.get(
            f"/v1/vehicles/{row['vehicle_id']}/profile", headers=tenant.headers
        ).json()["h0"]
        for row in rows
    }
    return calibrate(
        [row["vehicle_id"] for row in rows],
        [row["exposure_trips"] for row in rows],
        [row["claim_count"] for row in rows],
        [h0[row["vehicle_id"]] for row in rows],
        claim_amounts=[a for row in rows for a in row["claim_amounts"]],
    )


def test_a_calibration_is_models_calibrate_on_the_mle_basis(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    unknown_row = {**fleet[0], "vehicle_id": "nobody"}
    answer = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "rows": [*fleet, unknown_row]},
        headers=tenant.headers,
    )
    assert answer.status_code == 201, answer.text
    body = answer.json()
    reference = expected(client, tenant, fleet)
    # The same inputs through the same fits: only JSON's round trip of floats between.
    assert body["proportional"]["kappa"] == pytest.approx(reference.proportional.kappa, rel=1e-12)
    assert body["elastic"]["b"] == pytest.approx(reference.elastic.b, rel=1e-9)
    assert body["baseline"]["deviance"] == pytest.approx(reference.baseline.deviance, rel=1e-9)
    assert body["proportional"]["cv_deviance"] == pytest.approx(
        reference.cross_validation.proportional, rel=1e-9
    )
    cv = reference.cross_validation
    for model, balance in (
        ("proportional", cv.proportional_balance),
        ("elastic", cv.elastic_balance),
        ("baseline", cv.baseline_balance),
    ):
        assert body[model]["cv_actual_over_expected"] == pytest.approx(balance, rel=1e-9)
    assert body["validation"]["gini"] == pytest.approx(reference.validation.gini, rel=1e-9)
    assert body["severity"]["mean"] == pytest.approx(reference.severity.mean, rel=1e-9)
    assert len(body["validation"]["groups"]) == 5  # below 50 vehicles
    assert body["unknown_vehicles"] == ["nobody"]
    assert (body["basis"], body["prior_id"], body["active"], body["stale"]) == (
        "mle",
        None,
        False,
        False,
    )
    assert body["n_vehicles"] == 30
    # The interval holds the truth here (one fleet: a sanity check, not a coverage test).
    assert body["proportional"]["kappa_ci95"]["low"] < body["proportional"]["kappa"]


def claims_csv(rows: list[dict[str, Any]]) -> bytes:
    """Claim rows as the CSV upload takes them (claim_amounts a JSON array in its field)."""
    text = io.StringIO()
    writer = csv.DictWriter(
        text,
        fieldnames=[
            "vehicle_id",
            "period_start",
            "period_end",
            "exposure_trips",
            "claim_count",
            "claim_amounts",
        ],
    )
    writer.writeheader()
    for row in rows:
        writer.writerow({**row, "claim_amounts": json.dumps(row["claim_amounts"])})
    return text.getvalue().encode()


def test_a_csv_upload_fits_like_the_same_rows_as_json(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    answer = client.post(
        "/v1/calibrations?currency=EUR&activate=true",
        content=claims_csv(fleet),
        headers={**tenant.headers, "Content-Type": "text/csv"},
    )
    assert answer.status_code == 201, answer.text
    body = answer.json()
    reference = expected(client, tenant, fleet)
    assert body["proportional"]["kappa"] == pytest.approx(reference.proportional.kappa, rel=1e-12)
    assert body["active"] is True
    active = client.get("/v1/calibrations", headers=tenant.headers).json()["items"]
    assert [item["active"] for item in active] == [True]


@pytest.mark.parametrize(
    ("line", "field", "bad"),
    [
        (3, "claim_count", "-1"),
        (2, "period_start", "yesterday"),
        (4, "exposure_trips", "lots"),
    ],
)
def test_a_bad_csv_row_is_named_by_line_and_column_and_nothing_is_stored(
    client: TestClient,
    tenant: TenantKey,
    fleet: list[dict[str, Any]],
    line: int,
    field: str,
    bad: str,
) -> None:
    lines = ["vehicle_id,period_start,period_end,exposure_trips,claim_count"]
    for row in fleet[:4]:
        lines.append(
            f"{row['vehicle_id']},{row['period_start']},{row['period_end']},"
            f"{row['exposure_trips']},{row['claim_count']}"
        )
    columns = lines[0].split(",")
    cells = lines[line - 1].split(",")
    cells[columns.index(field)] = bad
    lines[line - 1] = ",".join(cells)
    answer = client.post(
        "/v1/calibrations?currency=EUR",
        content="\n".join(lines).encode(),
        headers={**tenant.headers, "Content-Type": "text/csv"},
    )
    assert answer.status_code == 422, answer.text
    issue = answer.json()["errors"][0]
    assert issue["field"] == f"rows.{line - 2}.{field}"
    assert f"line {line}" in issue["detail"]
    assert client.get("/v1/calibrations", headers=tenant.headers).json()["items"] == []


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"claim_count": -1}, "rows.0.claim_count"),
        ({"exposure_trips": 0.0, "claim_count": 2, "claim_amounts": [1.0, 2.0]}, "rows.0"),
        ({"claim_amounts": [-5.0]}, "rows.0"),
    ],
)
def test_bad_json_rows_are_named_and_nothing_is_stored(
    client: TestClient,
    tenant: TenantKey,
    fleet: list[dict[str, Any]],
    change: dict[str, Any],
    field: str,
) -> None:
    rows = [{**fleet[0], "claim_count": 1, "claim_amounts": [10.0], **change}, *fleet[1:]]
    answer = client.post(
        "/v1/calibrations", json={"currency": "EUR", "rows": rows}, headers=tenant.headers
    )
    assert answer.status_code == 422, answer.text
    assert answer.json()["errors"][0]["field"] == field
    assert client.get("/v1/calibrations", headers=tenant.headers).json()["items"] == []


def test_a_csv_without_a_currency_is_a_problem_naming_it(
    client: TestClient, tenant: TenantKey
) -> None:
    answer = client.post(
        "/v1/calibrations",
        content=b"vehicle_id,period_start,period_end,exposure_trips,claim_count\n",
        headers={**tenant.headers, "Content-Type": "text/csv"},
    )
    assert answer.status_code == 422
    assert answer.json()["errors"][0]["field"] == "query.currency"


def test_unknown_and_malformed_calibration_ids(client: TestClient, tenant: TenantKey) -> None:
    unknown = "cal_" + "0" * 32
    assert client.get(f"/v1/calibrations/{unknown}", headers=tenant.headers).status_code == 404
    activated = client.post(f"/v1/calibrations/{unknown}/activate", headers=tenant.headers)
    assert activated.status_code == 404
    assert client.get("/v1/calibrations/cal_x", headers=tenant.headers).status_code == 422


def test_quotes_use_the_active_calibration_and_say_when_it_is_stale(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    made = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "rows": fleet, "activate": True},
        headers=tenant.headers,
    ).json()
    request = {key: value for key, value in QUOTE.items() if key != "severity"}
    quote = client.post("/v1/quotes", json={**request, "vehicle_id": "v-1"}, headers=tenant.headers)
    assert quote.status_code == 201, quote.text
    body = quote.json()
    assert body["calibration_id"] == made["calibration_id"]
    assert body["calibration_stale"] is False
    assert body["pricing"]["claims_per_crash"] == made["proportional"]["kappa"]
    assert body["severity"] == {"mean": made["severity"]["mean"], "cv": made["severity"]["cv"]}
    profile = client.get("/v1/vehicles/v-1/profile", headers=tenant.headers).json()
    assert body["expected_claims_per_year"] == pytest.approx(
        made["proportional"]["kappa"] * body["trips_per_year"] * profile["h0"], rel=1e-12
    )
    # A request's own values win.
    own = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "v-1", "pricing": {"claims_per_crash": 2.0}},
        headers=tenant.headers,
    ).json()
    assert own["pricing"]["claims_per_crash"] == 2.0
    assert own["severity"] == QUOTE["severity"]
    # Another prior makes the calibration stale until a new one is fitted.
    client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    later = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "v-1"}, headers=tenant.headers
    ).json()
    assert later["calibration_stale"] is True
    read = client.get(f"/v1/calibrations/{made['calibration_id']}", headers=tenant.headers)
    assert read.json()["stale"] is True


def test_an_exposure_in_hours_becomes_trips_by_the_expected_trip_length(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    profiles = {
        row["vehicle_id"]: client.get(
            f"/v1/vehicles/{row['vehicle_id']}/profile", headers=tenant.headers
        ).json()
        for row in fleet
    }
    # Hours chosen so that each row's trips are as before: trips x trip length / 3600.
    in_hours = [
        {
            key: value
            for key, value in {
                **row,
                "exposure_hours": row["exposure_trips"]
                * profiles[row["vehicle_id"]]["expected_trip_s"]
                / 3600,
            }.items()
            if key != "exposure_trips"
        }
        for row in fleet
    ]
    answer = client.post(
        "/v1/calibrations", json={"currency": "EUR", "rows": in_hours}, headers=tenant.headers
    )
    assert answer.status_code == 201, answer.text
    reference = expected(client, tenant, fleet)
    # hours * 3600 / L recovers the trips to rounding (a few ulps).
    assert answer.json()["proportional"]["kappa"] == pytest.approx(
        reference.proportional.kappa, rel=1e-12
    )


def test_an_idempotency_key_covers_the_query_in_any_order(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    """The query is part of the request's identity: a key reused with `?currency=USD&
    activate=true` is another request (a 422), not a replay of the EUR, inactive one; the same
    pairs in another order are the same request."""
    body = claims_csv(fleet)
    headers = {**tenant.headers, "Content-Type": "text/csv", "Idempotency-Key": "claims-2025"}
    first = client.post("/v1/calibrations?currency=EUR", content=body, headers=headers)
    assert first.status_code == 201, first.text
    other = client.post(
        "/v1/calibrations?currency=USD&activate=true", content=body, headers=headers
    )
    assert other.status_code == 422, other.text
    assert other.json()["errors"][0]["field"] == "Idempotency-Key"
    listed = client.get("/v1/calibrations", headers=tenant.headers).json()["items"]
    assert [(item["currency"], item["active"]) for item in listed] == [("EUR", False)]

    headers["Idempotency-Key"] = "claims-2025-usd"
    made = client.post("/v1/calibrations?currency=USD&activate=true", content=body, headers=headers)
    assert made.status_code == 201, made.text
    replayed = client.post(
        "/v1/calibrations?activate=true&currency=USD", content=body, headers=headers
    )
    assert replayed.status_code == 201, replayed.text
    assert replayed.headers["Idempotent-Replayed"] == "true"
    assert replayed.json()["calibration_id"] == made.json()["calibration_id"]


def test_a_calibrations_severity_prices_only_quotes_in_its_currency(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    """The severity is money in the calibration's currency; kappa is a ratio of counts. A
    quote in another currency gives its own severity or is a 422 naming `currency` (it had
    priced one vehicle EUR 64.12, JPY 64 and KWD 64.120)."""
    made = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "rows": fleet, "activate": True},
        headers=tenant.headers,
    ).json()
    request = {key: value for key, value in QUOTE.items() if key != "severity"}
    for currency in ("JPY", "KWD"):
        refused = client.post(
            "/v1/quotes",
            json={**request, "vehicle_id": "v-1", "currency": currency},
            headers=tenant.headers,
        )
        assert refused.status_code == 422, refused.text
        problem = refused.json()
        assert [issue["field"] for issue in problem["errors"]] == ["currency"]
        assert "EUR" in problem["detail"]
        assert currency in problem["detail"]
    euro = client.post("/v1/quotes", json={**request, "vehicle_id": "v-1"}, headers=tenant.headers)
    assert euro.status_code == 201, euro.text
    # With its own severity a yen quote is priced, on the calibration's kappa all the same.
    yen = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "v-1", "currency": "JPY", "severity": {"mean": 700_000}},
        headers=tenant.headers,
    )
    assert yen.status_code == 201, yen.text
    assert yen.json()["pricing"]["claims_per_crash"] == made["proportional"]["kappa"]
    assert yen.json()["severity"]["mean"] == 700_000
    assert yen.json()["expected_claims_per_year"] == pytest.approx(
        euro.json()["expected_claims_per_year"], rel=1e-12
    )


def test_unknown_vehicles_are_counted_and_at_most_a_hundred_listed(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    """Every unknown id was stored, cached and returned (56 MB answers): now the first
    MAX_UNKNOWN_VEHICLES_LISTED in sorted order are listed and all are counted."""
    unknown = [f"nobody-{index:04d}" for index in range(MAX_UNKNOWN_VEHICLES_LISTED + 50)]
    rows = [*fleet, *({**fleet[0], "vehicle_id": vehicle_id} for vehicle_id in unknown[::-1])]
    answer = client.post(
        "/v1/calibrations", json={"currency": "EUR", "rows": rows}, headers=tenant.headers
    )
    assert answer.status_code == 201, answer.text
    made = answer.json()
    assert made["unknown_vehicles"] == unknown[:MAX_UNKNOWN_VEHICLES_LISTED]
    assert made["unknown_vehicles_count"] == len(unknown)
    read = client.get(f"/v1/calibrations/{made['calibration_id']}", headers=tenant.headers)
    assert read.json() == made
    listed = client.get("/v1/calibrations", headers=tenant.headers).json()["items"]
    assert listed == [made]


def test_excluded_vehicles_are_counted_and_at_most_a_hundred_listed(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    """A known vehicle without an h0 to calibrate on is left out with its reason: the first
    MAX_EXCLUDED_VEHICLES_LISTED in the rows' order are listed and all are counted (a tenant
    of a million such vehicles stored, cached and answered a million reasons)."""
    never_erred = [f"calm-{index:04d}" for index in range(MAX_EXCLUDED_VEHICLES_LISTED + 10)]
    for vehicle_id in never_erred:  # h0 = 0 at the MLE: no error move, no prior
        trip = {"trip_id": "t", "frames": {"t_s": [0, 0.1, 0.2], "ttc_s": [None, 2.3, None]}}
        posted = client.post(f"/v1/vehicles/{vehicle_id}/trips", json=trip, headers=tenant.headers)
        assert posted.status_code == 201, posted.text
    rows = [*fleet, *({**fleet[0], "vehicle_id": vehicle_id} for vehicle_id in never_erred)]
    answer = client.post(
        "/v1/calibrations", json={"currency": "EUR", "rows": rows}, headers=tenant.headers
    )
    assert answer.status_code == 201, answer.text
    made = answer.json()
    listed = [vehicle["vehicle_id"] for vehicle in made["excluded_vehicles"]]
    assert listed == never_erred[:MAX_EXCLUDED_VEHICLES_LISTED]
    assert made["excluded_vehicles_count"] == len(never_erred)
    assert made["excluded_vehicles"][0]["reason"].startswith("h0 is 0")
    assert made["n_vehicles"] == len({row["vehicle_id"] for row in fleet})


def test_a_calibration_stored_before_the_counts_reads_back_with_them() -> None:
    """Stored calibrations never change: one stored with its whole lists (and no counts) reads
    back with the counts of its lists and the first MAX_UNKNOWN_VEHICLES_LISTED (and
    MAX_EXCLUDED_VEHICLES_LISTED) of them."""
    example = CalibrationOut.model_json_schema()["examples"][0]
    counts = ("unknown_vehicles_count", "excluded_vehicles_count")
    older = {key: value for key, value in example.items() if key not in counts}
    few = CalibrationOut.model_validate({**older, "unknown_vehicles": ["a", "b", "c"]})
    assert (few.unknown_vehicles, few.unknown_vehicles_count) == (["a", "b", "c"], 3)
    assert (few.excluded_vehicles, few.excluded_vehicles_count) == ([], 0)
    every = [f"v-{index:04d}" for index in range(250)]
    reasons = [{"vehicle_id": vehicle_id, "reason": "h0 is 0"} for vehicle_id in every]
    many = CalibrationOut.model_validate(
        {**older, "unknown_vehicles": every, "excluded_vehicles": reasons}
    )
    assert many.unknown_vehicles == every[:MAX_UNKNOWN_VEHICLES_LISTED]
    assert many.unknown_vehicles_count == 250
    excluded = [vehicle.vehicle_id for vehicle in many.excluded_vehicles]
    assert excluded == every[:MAX_EXCLUDED_VEHICLES_LISTED]
    assert many.excluded_vehicles_count == 250


MAX_ROWS = 5


@pytest.fixture
def few_rows(settings: Settings, client: TestClient) -> Iterator[TestClient]:
    """The service with RISKPRICING_MAX_CLAIM_ROWS at MAX_ROWS."""
    limited = settings.model_copy(update={"max_claim_rows": MAX_ROWS})
    with TestClient(create_app(limited), raise_server_exceptions=False) as limited_client:
        yield limited_client


@pytest.mark.parametrize("form", ["json", "csv"])
def test_more_claim_rows_than_the_limit_are_refused_before_they_are_validated(
    few_rows: TestClient, tenant: TenantKey, form: str
) -> None:
    """The rows are counted first: every row here is invalid, and the answer is the limit
    (`rows`, RISKPRICING_MAX_CLAIM_ROWS), not a row's error."""
    bad = {
        "vehicle_id": "v-0",
        "period_start": "2025-01-01",
        "period_end": "2024-01-01",  # before its start
        "exposure_trips": 10.0,
        "claim_count": 0,
        "claim_amounts": [],
    }
    rows = [bad] * (MAX_ROWS + 1)
    if form == "json":
        answer = few_rows.post(
            "/v1/calibrations", json={"currency": "EUR", "rows": rows}, headers=tenant.headers
        )
    else:
        answer = few_rows.post(
            "/v1/calibrations?currency=EUR",
            content=claims_csv(rows),
            headers={**tenant.headers, "Content-Type": "text/csv"},
        )
    assert answer.status_code == 422, answer.text
    problem = answer.json()
    assert problem["type"].endswith("/limit-exceeded")
    assert (problem["field"], problem["limit"]) == ("rows", MAX_ROWS)
    at_the_limit = few_rows.post(
        "/v1/calibrations",
        json={"currency": "EUR", "rows": rows[:MAX_ROWS]},
        headers=tenant.headers,
    )
    assert at_the_limit.status_code == 422, at_the_limit.text
    assert at_the_limit.json()["type"].endswith("/validation-error")  # its rows were read


def test_an_idempotency_record_past_its_lifetime_frees_the_key_and_is_pruned(
    client: TestClient,
    tenant: TenantKey,
    fleet: list[dict[str, Any]],
    database_url: str,
    settings: Settings,
) -> None:
    """A record older than RISKPRICING_IDEMPOTENCY_TTL_S is not replayed: the same key makes a
    new calibration; `prune_expired` deletes what is older than the lifetime, and only that."""
    from datetime import timedelta

    from sqlalchemy import update

    from app.db.base import utc_now
    from app.db.engine import make_engine, make_session_factory, make_write_engine
    from app.db.tables import IdempotencyRecord
    from app.services.idempotency import prune_expired

    body = {"currency": "EUR", "rows": fleet}
    fresh = {**tenant.headers, "Idempotency-Key": "claims-fresh"}
    assert client.post("/v1/calibrations", json=body, headers=fresh).status_code == 201
    headers = {**tenant.headers, "Idempotency-Key": "claims-expiring"}
    first = client.post("/v1/calibrations", json=body, headers=headers)
    assert first.status_code == 201, first.text
    engine = make_write_engine(make_engine(database_url))
    sessions = make_session_factory(engine)
    try:
        with sessions.begin() as session:
            session.execute(
                update(IdempotencyRecord)
                .where(IdempotencyRecord.key == "claims-expiring")
                .values(created_at=utc_now() - timedelta(seconds=settings.idempotency_ttl_s + 1))
            )
        again = client.post("/v1/calibrations", json=body, headers=headers)
        assert again.status_code == 201, again.text
        assert "Idempotent-Replayed" not in again.headers
        assert again.json()["calibration_id"] != first.json()["calibration_id"]
        replayed = client.post("/v1/calibrations", json=body, headers=headers)
        assert replayed.headers["Idempotent-Replayed"] == "true"

        with sessions.begin() as session:
            session.execute(
                update(IdempotencyRecord)
                .where(IdempotencyRecord.key == "claims-expiring")
                .values(created_at=utc_now() - timedelta(seconds=settings.idempotency_ttl_s + 1))
            )
        with sessions.begin() as session:
            assert prune_expired(session, settings.idempotency_ttl_s) >= 1
        with sessions() as session:
            keys = session.scalars(
                select(IdempotencyRecord.key).where(
                    IdempotencyRecord.key.in_(["claims-expiring", "claims-fresh"])
                )
            ).all()
        assert keys == ["claims-fresh"]
    finally:
        engine.dispose()


def _fitted(
    kappa: float, b: float, model: str, proportional: float, elastic: float
) -> ModelCalibration:
    """What `calibration_balance` reads of a calibration: kappa, b, the model and the
    out-of-fold balances."""
    cv = SimpleNamespace(proportional_balance=proportional, elastic_balance=elastic)
    return cast(
        ModelCalibration, SimpleNamespace(kappa=kappa, b=b, model=model, cross_validation=cv)
    )


def test_a_calibrations_balance_by_hand() -> None:
    """Proportional, kappa 0.5: vehicles at h0 0.001, 0.002 and 0.006 claim 0.0005, 0.001 and
    0.003 a trip, 0.0015 on average; a new vehicle at 0.004 claims 0.002, 4/3 of it. Elastic,
    kappa 2 and b 0.5: h0 0.01 and 0.04 give 0.2 and 0.4, 0.3 on average; 0.0025 gives 0.1, a
    third. Without a prior there is no new vehicle, and a NaN balance is null."""
    balance = calibration_balance(
        _fitted(0.5, 1.0, "proportional", 0.97, 1.5),
        new_h0=0.004,
        vehicle_h0=[0.001, 0.002, 0.006],
    )
    assert balance.new_vehicle_h0 == 0.004
    assert balance.new_vehicle_claims_per_trip == pytest.approx(0.002, rel=1e-15)
    assert balance.average_vehicle_claims_per_trip == pytest.approx(0.0015, rel=1e-15)
    assert balance.ratio == pytest.approx(4 / 3, rel=1e-15)
    assert (balance.cv_actual_over_expected, balance.vehicles) == (0.97, 3)
    elastic = calibration_balance(
        _fitted(2.0, 0.5, "elastic", 0.97, 1.04), new_h0=0.0025, vehicle_h0=[0.01, 0.04]
    )
    assert elastic.new_vehicle_claims_per_trip == pytest.approx(0.1, rel=1e-15)
    assert elastic.average_vehicle_claims_per_trip == pytest.approx(0.3, rel=1e-15)
    assert elastic.ratio == pytest.approx(1 / 3, rel=1e-15)
    assert elastic.cv_actual_over_expected == 1.04
    on_the_mle = calibration_balance(
        _fitted(0.5, 1.0, "proportional", math.nan, 1.0), new_h0=None, vehicle_h0=[0.002]
    )
    assert on_the_mle.model_dump() == {
        "new_vehicle_h0": None,
        "new_vehicle_claims_per_trip": None,
        "average_vehicle_claims_per_trip": pytest.approx(0.001, rel=1e-15),
        "ratio": None,
        "cv_actual_over_expected": None,
        "vehicles": 1,
    }


def test_a_calibration_reports_its_balance_on_either_basis(
    client: TestClient, tenant: TenantKey, fleet: list[dict[str, Any]]
) -> None:
    """On the mle: the average of kappa h0 over the vehicles' own h0, no new vehicle. On the
    posterior: a new vehicle at the h0 a new-vehicle quote is priced at, the average over the
    vehicles' posterior h0 (their profiles' credibility), the ratio, and the out-of-fold
    balance of the proportional model; older calibrations read back with none."""
    on_the_mle = client.post(
        "/v1/calibrations", json={"currency": "EUR", "rows": fleet}, headers=tenant.headers
    ).json()
    kappa = on_the_mle["proportional"]["kappa"]
    vehicles = sorted({row["vehicle_id"] for row in fleet})
    profiles = [
        client.get(f"/v1/vehicles/{vehicle}/profile", headers=tenant.headers).json()
        for vehicle in vehicles
    ]
    balance = on_the_mle["balance"]
    assert balance["average_vehicle_claims_per_trip"] == pytest.approx(
        kappa * float(np.mean([profile["h0"] for profile in profiles])), rel=1e-12
    )
    assert (balance["new_vehicle_h0"], balance["ratio"], balance["vehicles"]) == (None, None, 30)
    assert (
        balance["cv_actual_over_expected"] == on_the_mle["proportional"]["cv_actual_over_expected"]
    )
    client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    made = client.post(
        "/v1/calibrations",
        json={"currency": "EUR", "rows": fleet, "activate": True},
        headers=tenant.headers,
    ).json()
    kappa, balance = made["proportional"]["kappa"], made["balance"]
    request = {key: value for key, value in QUOTE.items() if key != "exposure"}
    new = client.post(
        "/v1/quotes?dry_run=true",
        json={
            **request,
            "vehicle_id": "brand-new",
            "new_vehicle": True,
            "exposure": {"trips_per_year": 1000},
        },
        headers=tenant.headers,
    ).json()
    assert balance["new_vehicle_h0"] == pytest.approx(new["accidents_per_trip"], rel=1e-12)
    assert balance["new_vehicle_claims_per_trip"] == pytest.approx(
        new["expected_claims_per_year"] / 1000, rel=1e-12
    )
    posterior = [
        client.get(f"/v1/vehicles/{vehicle}/profile", headers=tenant.headers).json()["credibility"][
            "h0_posterior_mean"
        ]
        for vehicle in vehicles
    ]
    average = kappa * float(np.mean(posterior))
    assert balance["average_vehicle_claims_per_trip"] == pytest.approx(average, rel=1e-12)
    assert balance["ratio"] == pytest.approx(
        balance["new_vehicle_claims_per_trip"] / average, rel=1e-12
    )
    assert balance["cv_actual_over_expected"] == made["proportional"]["cv_actual_over_expected"]
    listed = client.get("/v1/portfolio", headers=tenant.headers).json()
    assert listed["calibration"] == {
        "calibration_id": made["calibration_id"],
        "version": made["version"],
        "stale": False,
        "balance": balance,
    }
    older = {
        key: value
        for key, value in CalibrationOut.model_json_schema()["examples"][0].items()
        if key != "balance"
    }
    assert CalibrationOut.model_validate(older).balance is None
