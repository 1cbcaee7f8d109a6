"""Quotes: figures against models computed directly, overrides, idempotency, storage."""

from __future__ import annotations

import itertools
import string
from decimal import Decimal
from typing import Any

import iso4217
import pytest
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st
from pydantic import TypeAdapter, ValidationError

from app.schemas.profiles import ProfileOut
from app.schemas.quotes import MINOR_UNIT_DIGITS, CurrencyCode
from models import (
    RiskChain,
    TrafficExposure,
    claim_frequency,
    compound_poisson_moments,
    exit_analysis,
    price,
)
from tests.app.conftest import TenantKey
from tests.app.test_priors import MANUAL
from tests.app.trips import SPACE, simulated_trips

QUOTE: dict[str, Any] = {
    "currency": "EUR",
    "exposure": {"driving_hours_per_year": 400},
    "severity": {"mean": 4500, "cv": 1.2},
    "pricing": {"principle": "standard_deviation", "loading": 0.1, "expense_ratio": 0.25},
}


@pytest.fixture
def vehicle(client: TestClient, tenant: TenantKey) -> dict[str, Any]:
    """A vehicle with four simulated trips; returns its profile."""
    for body in simulated_trips(4, seed=21, p3=0.05):
        response = client.post(
            "/v1/vehicles/car-q/trips",
            json={**body, "density_veh_per_km": 20.0},
            headers=tenant.headers,
        )
        assert response.status_code == 201, response.text
    profile: dict[str, Any] = client.get(
        "/v1/vehicles/car-q/profile", headers=tenant.headers
    ).json()
    return profile


def expected_breakdown(
    profile: dict[str, Any],
    *,
    alpha: float | None = None,
    currency: str = "EUR",
    minor_unit_digits: int = 2,
) -> dict[str, str]:
    chain = RiskChain.from_parameters(
        SPACE,
        alpha=profile["alpha"] if alpha is None else alpha,
        beta=profile["beta"],
        p0=profile["p0_model"]["p0_at_reference"],
        p3=profile["p3"],
    )
    analysis = exit_analysis(chain)
    frequency = claim_frequency(
        [TrafficExposure(1.0, analysis.h0, analysis.expected_trip_s)], driving_hours_per_year=400
    )
    moments = compound_poisson_moments(
        frequency.expected_claims_per_year, severity_mean=4500, severity_cv=1.2
    )
    money = price(
        moments,
        principle="standard_deviation",
        loading=0.1,
        expense_ratio=0.25,
        currency=currency,
        minor_unit_digits=minor_unit_digits,
    )
    return {
        "pure_premium": str(money.pure_premium),
        "risk_loading": str(money.risk_loading),
        "expense_loading": str(money.expense_loading),
        "gross_premium": str(money.gross_premium),
    }


def test_a_quote_prices_the_latest_profile(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    response = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "car-q"}, headers=tenant.headers
    )
    assert response.status_code == 201, response.text
    quote = response.json()
    assert response.headers["location"] == f"/v1/quotes/{quote['quote_id']}"
    assert quote["profile_version"] == vehicle["version"]
    for name, value in expected_breakdown(vehicle).items():
        assert quote[name] == value, name
    parts = [Decimal(quote[n]) for n in ("pure_premium", "risk_loading", "expense_loading")]
    assert sum(parts) == Decimal(quote["gross_premium"])
    stored = client.get(f"/v1/quotes/{quote['quote_id']}", headers=tenant.headers)
    assert stored.status_code == 200
    assert stored.json() == quote


#: Minor units read off the ISO 4217 table by hand (not through the package under test).
ISO_4217_DIGITS = {
    "JPY": 0,
    "XPF": 0,  # the old hand table missed it (and priced it in hundredths)
    "EUR": 2,
    "BHD": 3,
    "KWD": 3,
    "IQD": 3,  # CLDR says 0: ISO 4217 is what counts
    "LYD": 3,  # missed by the old hand table
    "CLF": 4,  # the Unidad de Fomento, missed by the old hand table
}


def test_money_fields_are_rounded_to_the_iso_4217_minor_unit(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    for currency, digits in ISO_4217_DIGITS.items():
        response = client.post(
            "/v1/quotes",
            json={**QUOTE, "vehicle_id": "car-q", "currency": currency},
            headers=tenant.headers,
        )
        assert response.status_code == 201, (currency, response.text)
        quote = response.json()
        assert quote["currency"] == currency
        expected = expected_breakdown(vehicle, currency=currency, minor_unit_digits=digits)
        for name, value in expected.items():
            assert quote[name] == value, (currency, name)
            assert Decimal(quote[name]).as_tuple().exponent == -digits, (currency, name)
        parts = [Decimal(quote[n]) for n in ("pure_premium", "risk_loading", "expense_loading")]
        assert sum(parts) == Decimal(quote["gross_premium"]), currency


@pytest.mark.parametrize(
    ("currency", "says"),
    [
        ("ZZZ", "not an ISO 4217 currency code"),
        ("EUD", "not an ISO 4217 currency code"),
        ("XAU", "has no minor unit"),  # gold
        ("XDR", "has no minor unit"),  # the IMF's special drawing right
        ("XTS", "has no minor unit"),  # the test code
        ("XXX", "has no minor unit"),  # no currency
        ("eur", "should match pattern"),
        ("EURO", "should match pattern"),
    ],
)
def test_a_currency_that_cannot_be_priced_is_a_422_naming_currency_and_stores_nothing(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any], currency: str, says: str
) -> None:
    response = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q", "currency": currency},
        headers={**tenant.headers, "Idempotency-Key": f"quote-in-{currency}"},
    )
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == "application/problem+json"
    [error] = response.json()["errors"]
    assert error["field"] == "currency"
    assert error["pointer"] == "/currency"
    assert says in error["detail"]
    listed = client.get("/v1/vehicles/car-q/quotes", headers=tenant.headers).json()
    assert listed["items"] == []
    # Nothing was kept under the Idempotency-Key either: the same key prices a valid body.
    retried = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q"},
        headers={**tenant.headers, "Idempotency-Key": f"quote-in-{currency}"},
    )
    assert retried.status_code == 201, retried.text


def _iso_4217_table() -> tuple[dict[str, int], set[str]]:
    """The package's ISO 4217 XML read directly, not through its Currency enum: the digits of
    each code with a minor unit, and the codes whose minor unit is "N.A."."""
    digits: dict[str, int] = {}
    without: set[str] = set()
    for entry in iso4217.raw_xml.findall("CcyTbl/CcyNtry"):
        code, minor = entry.findtext("Ccy"), entry.findtext("CcyMnrUnts")
        if code is None or minor is None:  # e.g. Antarctica: no universal currency
            continue
        code, minor = code.strip(), minor.strip()
        if minor == "N.A.":
            without.add(code)
        else:
            assert digits.setdefault(code, int(minor)) == int(minor), code  # one per code
    return digits, without


CURRENCY = TypeAdapter(CurrencyCode)


def _accepts(code: str) -> bool:
    try:
        CURRENCY.validate_python(code)
    except ValidationError:
        return False
    return True


def test_the_minor_unit_table_is_the_iso_4217_table_for_every_code() -> None:
    """Every three-letter code (26^3 of them): the schema accepts exactly the ISO 4217 codes
    with a minor unit, and the service rounds each to the digits ISO 4217 gives it."""
    digits, without = _iso_4217_table()
    assert {"XAU", "XXX", "XTS"} <= without
    assert not digits.keys() & without
    for letters in itertools.product(string.ascii_uppercase, repeat=3):
        code = "".join(letters)
        assert _accepts(code) == (code in digits), code
        assert MINOR_UNIT_DIGITS.get(code) == digits.get(code), code
    assert len(MINOR_UNIT_DIGITS) == len(digits)
    # models.price rounds to 0..4 digits: every accepted currency can be priced.
    assert set(MINOR_UNIT_DIGITS.values()) <= set(range(5))
    assert {code: MINOR_UNIT_DIGITS[code] for code in ISO_4217_DIGITS} == ISO_4217_DIGITS


@given(st.text(max_size=5) | st.from_regex(r"[A-Z]{3}", fullmatch=True))
def test_the_schema_accepts_a_currency_exactly_when_it_has_a_minor_unit(code: str) -> None:
    assert _accepts(code) == (code in MINOR_UNIT_DIGITS)


def test_a_lower_alpha_override_lowers_the_premium(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    base = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "car-q"}, headers=tenant.headers
    ).json()
    upgraded = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q", "overrides": {"alpha": vehicle["alpha"] / 4}},
        headers=tenant.headers,
    ).json()
    assert upgraded["expected_claims_per_year"] < base["expected_claims_per_year"]
    assert Decimal(upgraded["gross_premium"]) < Decimal(base["gross_premium"])
    for name, value in expected_breakdown(vehicle, alpha=vehicle["alpha"] / 4).items():
        assert upgraded[name] == value, name


def test_a_higher_conflict_threshold_override_lowers_the_claims(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    lower = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q", "overrides": {"conflict_threshold_s": 1.4}},
        headers=tenant.headers,
    ).json()
    base = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "car-q"}, headers=tenant.headers
    ).json()
    assert base["expected_claims_per_year"] < lower["expected_claims_per_year"]


def test_idempotency_key_replays_and_refuses_another_body(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    headers = {**tenant.headers, "Idempotency-Key": "quote-once"}
    body = {**QUOTE, "vehicle_id": "car-q"}
    first = client.post("/v1/quotes", json=body, headers=headers)
    again = client.post("/v1/quotes", json=body, headers=headers)
    assert first.status_code == again.status_code == 201
    assert again.json() == first.json()
    assert again.headers["idempotent-replayed"] == "true"
    other = client.post("/v1/quotes", json={**body, "currency": "USD"}, headers=headers)
    assert other.status_code == 422
    assert other.json()["errors"][0]["field"] == "Idempotency-Key"
    listed = client.get("/v1/vehicles/car-q/quotes", headers=tenant.headers).json()
    assert [q["quote_id"] for q in listed["items"]] == [first.json()["quote_id"]]


def test_quotes_list_newest_first_in_pages(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    ids = [
        client.post(
            "/v1/quotes", json={**QUOTE, "vehicle_id": "car-q"}, headers=tenant.headers
        ).json()["quote_id"]
        for _ in range(5)
    ]
    seen: list[str] = []
    cursor = None
    while True:
        params = {"limit": 2, **({"cursor": cursor} if cursor else {})}
        page = client.get("/v1/vehicles/car-q/quotes", params=params, headers=tenant.headers).json()
        seen += [q["quote_id"] for q in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == ids[::-1]


def test_traffic_profile_weights_the_accident_probability(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    traffic = [
        {"share": 0.25, "density_veh_per_km": 10},
        {"share": 0.75, "flow_veh_per_h": 1500, "speed_km_per_h": 50},
    ]
    quote = client.post(
        "/v1/quotes",
        json={
            **QUOTE,
            "vehicle_id": "car-q",
            "traffic": traffic,
            "exposure": {"trips_per_year": 1000},
        },
        headers=tenant.headers,
    ).json()
    results = quote["traffic_results"]
    assert [r["density_veh_per_km"] for r in results] == [10, 30]
    accidents = 0.25 * results[0]["h0"] + 0.75 * results[1]["h0"]
    assert quote["accidents_per_trip"] == pytest.approx(accidents, rel=1e-12)
    assert quote["expected_claims_per_year"] == pytest.approx(1000 * accidents, rel=1e-12)
    bad = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q", "traffic": [{"share": 0.5, "density_veh_per_km": 3}]},
        headers=tenant.headers,
    )
    assert bad.status_code == 422
    assert bad.json()["errors"][0]["field"] == "traffic"


def test_unknown_vehicle_and_unidentifiable_profile(client: TestClient, tenant: TenantKey) -> None:
    missing = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "nope"}, headers=tenant.headers
    )
    assert missing.status_code == 404
    # Only free driving observed: alpha and beta are not identifiable.
    counts = {
        "config": {},
        "transitions": [{"from": 0, "to": 0, "count": 50}, {"from": 0, "to": 10, "count": 2}],
    }
    assert (
        client.post(
            "/v1/vehicles/car-free/state-counts", json=counts, headers=tenant.headers
        ).status_code
        == 201
    )
    refused = client.post(
        "/v1/quotes", json={**QUOTE, "vehicle_id": "car-free"}, headers=tenant.headers
    )
    assert refused.status_code == 422
    assert {e["field"] for e in refused.json()["errors"]} >= {"overrides.alpha", "overrides.beta"}


@pytest.mark.parametrize(
    ("content", "headers", "field"),
    [
        (b"{not json", {}, "body"),
        (b'{"vehicle_id": "car-q"}', {"Content-Type": "text/plain"}, "body"),
        (b"", {}, "body"),
        (b"[]", {}, "body"),
        (b'{"currency": "EUR"}', {}, "vehicle_id"),
        (
            b'{"vehicle_id": "car-q", "currency": "EUR", "exposure": {"trips_per_year": -1},'
            b' "severity": {"mean": 1000}}',
            {},
            "exposure.trips_per_year",
        ),
        (
            b'{"vehicle_id": "car-q", "currency": "EUR", "exposure": {"trips_per_year": 10},'
            b' "severity": {"mean": 1000}}',
            {"Idempotency-Key": "k" * 256},
            "header.Idempotency-Key",
        ),
    ],
)
def test_a_bad_quote_request_is_a_422_naming_the_field_and_stores_nothing(
    client: TestClient,
    tenant: TenantKey,
    vehicle: dict[str, Any],
    content: bytes,
    headers: dict[str, str],
    field: str,
) -> None:
    """The quote route reads its body and headers by hand: errors must read as elsewhere."""
    response = client.post(
        "/v1/quotes",
        content=content,
        headers={**tenant.headers, "Content-Type": "application/json", **headers},
    )
    assert response.status_code == 422, response.text
    assert response.headers["content-type"] == "application/problem+json"
    assert field in {error["field"] for error in response.json()["errors"]}
    listed = client.get("/v1/vehicles/car-q/quotes", headers=tenant.headers).json()
    assert listed["items"] == []


@pytest.mark.parametrize("authorization", [None, "bearer", "Basic abc", "Bearer   "])
def test_a_quote_without_a_bearer_key_is_a_401(
    client: TestClient, authorization: str | None
) -> None:
    headers = {"Authorization": authorization} if authorization is not None else {}
    response = client.post("/v1/quotes", content=b"{}", headers=headers)
    assert response.status_code == 401
    assert response.headers["www-authenticate"] == "Bearer"


def test_a_lowercase_bearer_scheme_is_accepted(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    response = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q"},
        headers={"Authorization": f"bearer {tenant.key}"},
    )
    assert response.status_code == 201, response.text


NO_ERROR_TRIP = {"trip_id": "calm", "frames": {"t_s": [0, 0.1, 0.2], "ttc_s": [None, 2.3, None]}}


def test_a_vehicle_whose_mle_reaches_no_accident_is_not_priced_at_zero(
    client: TestClient, tenant: TenantKey
) -> None:
    """h0 = 0 on the MLE (the data show no error) was issued at a gross premium of 0.00: it is
    a 422 naming the vehicle, the profile says so, and an active prior prices it."""
    posted = client.post("/v1/vehicles/calm/trips", json=NO_ERROR_TRIP, headers=tenant.headers)
    assert posted.status_code == 201, posted.text
    profile = client.get("/v1/vehicles/calm/profile", headers=tenant.headers).json()
    assert profile["h0"] == 0.0
    assert profile["priceable_on_mle"] is False
    request = {**QUOTE, "vehicle_id": "calm", "pricing": {"basis": "mle"}}
    for body in (request, {**QUOTE, "vehicle_id": "calm"}):  # asked for, and by default
        refused = client.post("/v1/quotes", json=body, headers=tenant.headers)
        assert refused.status_code == 422, refused.text
        problem = refused.json()
        assert problem["type"].endswith("/not-priceable")
        assert [issue["field"] for issue in problem["errors"]] == ["vehicle_id"]
        assert "no error" in problem["detail"]
        assert "prior" in problem["detail"]
    assert client.get("/v1/vehicles/calm/quotes", headers=tenant.headers).json()["items"] == []
    prior = client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    assert prior.status_code == 201, prior.text
    priced = client.post("/v1/quotes", json={**QUOTE, "vehicle_id": "calm"}, headers=tenant.headers)
    assert priced.status_code == 201, priced.text
    assert priced.json()["basis"] == "posterior_mean"
    assert Decimal(priced.json()["gross_premium"]) > 0


def test_a_profile_says_p0_at_the_reference_density_and_whether_the_mle_prices_it(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any]
) -> None:
    """The top-level `p0` was null while `p0_model.p0_at_reference` held it; older stored
    profiles (without `p0` and `priceable_on_mle`) read back with both filled."""
    assert vehicle["p0"] == vehicle["p0_model"]["p0_at_reference"]
    assert vehicle["p0"] is not None
    assert vehicle["priceable_on_mle"] is True
    older = {key: value for key, value in vehicle.items() if key not in ("p0", "priceable_on_mle")}
    read = ProfileOut.model_validate(older)
    assert read.p0 == vehicle["p0"]
    assert read.priceable_on_mle is True
    unidentified = ProfileOut.model_validate(
        {**older, "p0_model": None, "unidentifiable_parameters": ["alpha", "beta"], "h0": None}
    )
    assert unidentified.p0 is None
    assert unidentified.priceable_on_mle is False


@pytest.mark.parametrize("basis", ["mle", "posterior_mean"])
def test_traffic_shares_that_do_not_sum_to_one_are_an_error_at_traffic(
    client: TestClient, tenant: TenantKey, vehicle: dict[str, Any], basis: str
) -> None:
    """On the posterior the error pointed at `/shares`, a field no request has."""
    activated = client.post("/v1/priors", json={**MANUAL, "activate": True}, headers=tenant.headers)
    assert activated.status_code == 201, activated.text
    traffic = [
        {"share": 0.5, "density_veh_per_km": 10.0},
        {"share": 0.4, "density_veh_per_km": 30.0},
    ]
    answer = client.post(
        "/v1/quotes",
        json={**QUOTE, "vehicle_id": "car-q", "traffic": traffic, "pricing": {"basis": basis}},
        headers=tenant.headers,
    )
    assert answer.status_code == 422, answer.text
    issues = answer.json()["errors"]
    assert [(issue["field"], issue["pointer"]) for issue in issues] == [("traffic", "/traffic")]
    assert "sum to" in issues[0]["detail"]
