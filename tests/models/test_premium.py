"""From the chain to a premium (docs/model.md, section 8).

References: figures by hand (chosen to be exact in binary where the test needs equality), a
Monte Carlo compound Poisson sum with gamma severities, and the exact binary value of a float
(Decimal(float) is exact) for the half-even rounding at the end.
"""

from __future__ import annotations

import math
from decimal import Decimal
from typing import cast

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from models import (
    LossMoments,
    PremiumPrinciple,
    RiskChain,
    StateSpace,
    TrafficExposure,
    calibrated_claim_frequency,
    claim_frequency,
    compound_poisson_moments,
    exit_analysis,
    price,
    risk_premium,
)
from models.errors import InvalidParameterError, ModelError

CENT = Decimal("0.01")

TRAFFIC = [
    TrafficExposure(share=0.25, accident_probability=1e-4, expected_trip_s=300.0),
    TrafficExposure(share=0.75, accident_probability=4e-4, expected_trip_s=500.0),
]


# --- frequency --------------------------------------------------------------------------------


def test_claim_frequency_from_trips() -> None:
    got = claim_frequency(TRAFFIC, trips_per_year=1000.0, claims_per_crash=1.5)
    per_trip = 0.25 * 1e-4 + 0.75 * 4e-4  # 3.25e-4
    assert got.accidents_per_trip == pytest.approx(per_trip, rel=1e-14)  # a few roundings
    assert got.trips_per_year == 1000.0
    assert got.claims_per_crash == 1.5
    assert got.expected_claims_per_year == pytest.approx(1.5 * 1000 * per_trip, rel=1e-14)


def test_claim_frequency_from_driving_hours() -> None:
    got = claim_frequency(TRAFFIC, driving_hours_per_year=200.0)
    # 200 h = 720000 s over a mean trip of 0.25 * 300 + 0.75 * 500 = 450 s: 1600 trips.
    assert got.trips_per_year == pytest.approx(1600.0, rel=1e-14)  # a few roundings
    assert got.claims_per_crash == 1.0  # the default kappa
    assert got.expected_claims_per_year == pytest.approx(1600 * 3.25e-4, rel=1e-14)


def test_claim_frequency_from_fitted_chains() -> None:
    # The items a quote builds: h(0) and the trip length of the chain at each traffic.
    space = StateSpace.from_config()
    items = []
    for share, p0 in ((0.4, 0.9), (0.6, 0.7)):
        chain = RiskChain.from_parameters(space, alpha=0.1, beta=0.2, p0=p0, p3=0.01)
        analysis = exit_analysis(chain)
        items.append(TrafficExposure(share, analysis.h0, analysis.expected_trip_s))
    got = claim_frequency(items, driving_hours_per_year=300.0)
    trips = 300 * 3600 / (0.4 * items[0].expected_trip_s + 0.6 * items[1].expected_trip_s)
    per_trip = 0.4 * items[0].accident_probability + 0.6 * items[1].accident_probability
    assert got.expected_claims_per_year == pytest.approx(trips * per_trip, rel=1e-13)  # roundings


def item(share: float, accident_probability: float = 1e-4) -> TrafficExposure:
    return TrafficExposure(share, accident_probability, expected_trip_s=300.0)


@pytest.mark.parametrize(
    ("traffic", "field"),
    [
        ([], "traffic"),
        ([item(0.5), item(0.4)], "traffic"),  # shares sum to 0.9
        ([item(-0.1), item(1.1)], "traffic[0].share"),
        ([item(1.0, 1.5)], "traffic[0].accident_probability"),
        ([item(0.5), item(0.5, math.nan)], "traffic[1].accident_probability"),
    ],
)
def test_claim_frequency_rejects_bad_traffic(traffic: list[TrafficExposure], field: str) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        claim_frequency(traffic, trips_per_year=100.0)
    assert raised.value.field == field


def test_shares_summing_to_one_within_rounding_are_accepted() -> None:
    tenths = [TrafficExposure(0.1, 1e-4, 300.0) for _ in range(10)]  # sum(0.1 * 10) != 1.0
    got = claim_frequency(tenths, trips_per_year=100.0)
    assert got.accidents_per_trip == pytest.approx(1e-4, rel=1e-14)  # ten roundings


def test_claim_frequency_needs_exactly_one_exposure() -> None:
    for kwargs in ({}, {"trips_per_year": 10.0, "driving_hours_per_year": 10.0}):
        with pytest.raises(InvalidParameterError) as raised:
            claim_frequency(TRAFFIC, **kwargs)
        assert raised.value.field == "exposure"


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"trips_per_year": -1.0}, "trips_per_year"),
        ({"trips_per_year": math.inf}, "trips_per_year"),
        ({"driving_hours_per_year": math.nan}, "driving_hours_per_year"),
        ({"trips_per_year": 10.0, "claims_per_crash": -0.5}, "claims_per_crash"),
    ],
)
def test_claim_frequency_rejects_bad_exposure(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        claim_frequency(TRAFFIC, **kwargs)
    assert raised.value.field == field
    assert isinstance(raised.value, ModelError)


def test_driving_hours_reject_a_negative_trip_length_on_any_item() -> None:
    # The share-weighted mean 0.5 * -100 + 0.5 * 500 = 200 s is positive, but the first item's
    # trip length is not a length: the exposure would silently become 1800 trips.
    traffic = [TrafficExposure(0.5, 1e-4, -100.0), TrafficExposure(0.5, 1e-4, 500.0)]
    with pytest.raises(InvalidParameterError) as raised:
        claim_frequency(traffic, driving_hours_per_year=100.0)
    assert raised.value.field == "traffic[0].expected_trip_s"


def test_driving_hours_need_a_finite_trip_length() -> None:
    never_ending = [TrafficExposure(1.0, 0.0, math.inf)]
    with pytest.raises(InvalidParameterError) as raised:
        claim_frequency(never_ending, driving_hours_per_year=100.0)
    # The item whose trip never ends is the one to name.
    assert raised.value.field == "traffic[0].expected_trip_s"


def test_the_frequency_rule_of_either_model() -> None:
    proportional = calibrated_claim_frequency(TRAFFIC, kappa=0.6, trips_per_year=1000.0)
    assert proportional == claim_frequency(TRAFFIC, trips_per_year=1000.0, claims_per_crash=0.6)
    elastic = calibrated_claim_frequency(TRAFFIC, kappa=0.02, b=0.5, driving_hours_per_year=200.0)
    # 200 h over a mean trip of 450 s is 1600 trips; a few roundings: 1e-14.
    by_hand = 0.02 * 1600 * (0.25 * 1e-4**0.5 + 0.75 * 4e-4**0.5)
    assert elastic.expected_claims_per_year == pytest.approx(by_hand, rel=1e-14)
    assert elastic.trips_per_year == pytest.approx(1600.0, rel=1e-14)
    with pytest.raises(InvalidParameterError) as caught:
        calibrated_claim_frequency(TRAFFIC, kappa=0.6, b=-0.5, trips_per_year=1000.0)
    assert caught.value.field == "b"
    with pytest.raises(InvalidParameterError) as caught:
        calibrated_claim_frequency(TRAFFIC, kappa=-1.0, b=0.5, trips_per_year=1000.0)
    assert caught.value.field == "claims_per_crash"


# --- aggregate loss ---------------------------------------------------------------------------


def test_compound_poisson_moments_by_hand() -> None:
    got = compound_poisson_moments(0.5, severity_mean=200.0, severity_cv=0.5)
    assert got.mean == 100.0  # 0.5 * 200, exact
    assert got.variance == 25_000.0  # 0.5 * 200^2 * 1.25, exact
    assert got.standard_deviation == pytest.approx(math.sqrt(25_000.0), rel=1e-15)


def test_compound_poisson_moments_match_monte_carlo() -> None:
    lam, mu, cv = 3.0, 1000.0, 0.8
    rng = np.random.default_rng(20240611)
    years = 400_000
    claims = rng.poisson(lam, size=years)
    # Gamma severities with mean mu and cv: shape 1 / cv^2, scale mu cv^2.
    severities = rng.gamma(1.0 / cv**2, mu * cv**2, size=int(claims.sum()))
    totals = np.bincount(np.repeat(np.arange(years), claims), weights=severities, minlength=years)
    got = compound_poisson_moments(lam, severity_mean=mu, severity_cv=cv)
    mean, variance = float(totals.mean()), float(totals.var(ddof=1))
    # 4.5 Monte Carlo standard errors (of the mean, and of the sample variance from the sample
    # fourth central moment): a correct formula fails with probability ~1e-5.
    se_mean = math.sqrt(variance / years)
    fourth = float(np.mean((totals - mean) ** 4))
    se_variance = math.sqrt((fourth - variance**2) / years)
    assert abs(got.mean - mean) < 4.5 * se_mean
    assert abs(got.variance - variance) < 4.5 * se_variance
    # The tolerance is tight enough to tell the compound variance from a Poisson-only lam mu^2.
    assert 4.5 * se_variance < 0.5 * lam * mu**2 * cv**2


def test_mixed_poisson_moments_by_hand() -> None:
    """docs/model.md, section 10: Var(S) = E[lambda] mu^2 (1 + cv^2) + Var(lambda) mu^2; the mean
    unchanged."""
    got = compound_poisson_moments(0.5, severity_mean=200.0, severity_cv=0.5, claims_variance=0.04)
    assert got.mean == 100.0
    assert got.variance == 25_000.0 + 0.04 * 200.0**2  # exact in binary: 26,600


def test_mixed_poisson_moments_match_monte_carlo() -> None:
    # lambda ~ Gamma (a posterior's spread), N | lambda ~ Poisson, Gamma severities: the law of
    # total variance gives E[lambda] mu^2 (1 + cv^2) + Var[lambda] mu^2.
    shape, scale, mu, cv = 2.0, 0.75, 1000.0, 0.8
    rng = np.random.default_rng(20261218)
    years = 400_000
    lam = rng.gamma(shape, scale, size=years)
    claims = rng.poisson(lam)
    severities = rng.gamma(1.0 / cv**2, mu * cv**2, size=int(claims.sum()))
    totals = np.bincount(np.repeat(np.arange(years), claims), weights=severities, minlength=years)
    got = compound_poisson_moments(
        shape * scale, severity_mean=mu, severity_cv=cv, claims_variance=shape * scale**2
    )
    mean, variance = float(totals.mean()), float(totals.var(ddof=1))
    # 4.5 Monte Carlo standard errors, as for the plain compound Poisson above.
    se_mean = math.sqrt(variance / years)
    se_variance = math.sqrt((float(np.mean((totals - mean) ** 4)) - variance**2) / years)
    assert abs(got.mean - mean) < 4.5 * se_mean
    assert abs(got.variance - variance) < 4.5 * se_variance
    # Tight enough to tell the mixed variance from the plain one (which leaves out Var[lambda]).
    assert 4.5 * se_variance < shape * scale**2 * mu**2


@pytest.mark.parametrize(
    ("inputs", "field"),
    [
        ((-0.1, 1.0, 0.5), "expected_claims_per_year"),
        ((1.0, math.nan, 0.5), "severity.mean"),
        ((1.0, -5.0, 0.5), "severity.mean"),
        ((1.0, 1.0, -0.5), "severity.cv"),
        ((1.0, 1.0, math.inf), "severity.cv"),
    ],
)
def test_compound_poisson_rejects_bad_inputs(
    inputs: tuple[float, float, float], field: str
) -> None:
    claims, mean, cv = inputs
    with pytest.raises(InvalidParameterError) as raised:
        compound_poisson_moments(claims, severity_mean=mean, severity_cv=cv)
    assert raised.value.field == field


@pytest.mark.parametrize("spread", [-1e-9, math.nan, math.inf])
def test_mixed_poisson_rejects_a_bad_claims_variance(spread: float) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        compound_poisson_moments(1.0, severity_mean=1.0, severity_cv=0.5, claims_variance=spread)
    assert raised.value.field == "claims_variance"


# --- principles and money ---------------------------------------------------------------------

MOMENTS = LossMoments(mean=100.0, variance=2500.0)  # sd 50


@pytest.mark.parametrize(
    ("principle", "loading", "expected"),
    [
        ("expected_value", 0.2, 120.0),  # (1 + 0.2) 100
        ("standard_deviation", 0.2, 110.0),  # 100 + 0.2 * 50
        ("variance", 0.002, 105.0),  # 100 + 0.002 * 2500
        ("expected_value", 0.0, 100.0),
    ],
)
def test_premium_principles_by_hand(
    principle: PremiumPrinciple, loading: float, expected: float
) -> None:
    got = risk_premium(MOMENTS, principle=principle, loading=loading)
    assert got == pytest.approx(expected, rel=1e-15)  # one or two roundings


def test_risk_premium_rejects_bad_inputs() -> None:
    with pytest.raises(InvalidParameterError) as raised:
        risk_premium(MOMENTS, principle="expected_value", loading=-0.1)
    assert raised.value.field == "loading"
    with pytest.raises(InvalidParameterError) as raised:
        risk_premium(MOMENTS, principle=cast(PremiumPrinciple, "percentile"), loading=0.1)
    assert raised.value.field == "principle"


def test_price_breakdown_by_hand() -> None:
    # sd principle: 100 + 0.5 * 50 = 125; gross 125 / (1 - 0.2) = 156.25, all exact in binary.
    got = price(
        MOMENTS, principle="standard_deviation", loading=0.5, expense_ratio=0.2, currency="EUR"
    )
    assert got.currency == "EUR"
    assert got.pure_premium == Decimal("100.00")
    assert got.risk_loading == Decimal("25.00")
    assert got.expense_loading == Decimal("31.25")
    assert got.gross_premium == Decimal("156.25")
    assert str(got.gross_premium) == "156.25"


def test_expense_loading_rounds_the_gross() -> None:
    # 125 / 0.7 = 178.571428...: gross 178.57, expense loading 178.57 - 125.00.
    got = price(
        MOMENTS, principle="standard_deviation", loading=0.5, expense_ratio=0.3, currency="EUR"
    )
    assert got.gross_premium == Decimal("178.57")
    assert got.expense_loading == Decimal("53.57")
    assert got.risk_loading == Decimal("25.00")


def test_rounding_happens_only_at_the_end() -> None:
    # E[S] = 0.004 rounds to 0.00, yet the loaded 0.008 and the gross 0.016 are worth a cent or
    # two: rounding E[S] first would price this at zero.
    got = price(
        LossMoments(mean=0.004, variance=0.0),
        principle="expected_value",
        loading=1.0,
        expense_ratio=0.5,
        currency="EUR",
    )
    assert got.pure_premium == Decimal("0.00")
    assert got.risk_loading == Decimal("0.01")
    assert got.gross_premium == Decimal("0.02")
    assert got.expense_loading == Decimal("0.01")


def priced_as_is(value: float, *, digits: int = 2) -> Decimal:
    """The gross premium of E[S] = value with no loading and no expenses."""
    got = price(
        LossMoments(mean=value, variance=0.0),
        principle="expected_value",
        loading=0.0,
        expense_ratio=0.0,
        currency="EUR",
        minor_unit_digits=digits,
    )
    assert got.pure_premium == got.gross_premium
    assert got.risk_loading == got.expense_loading == Decimal("0.00").scaleb(2 - digits)
    return got.gross_premium


@pytest.mark.parametrize(
    ("value", "half", "side", "expected"),
    [
        (0.125, "0.125", "exact", "0.12"),  # an exact binary half: to the even cent
        (0.375, "0.375", "exact", "0.38"),
        (math.nextafter(0.125, 1.0), "0.125", "above", "0.13"),
        (math.nextafter(0.375, 0.0), "0.375", "below", "0.37"),
        (2.675, "2.675", "below", "2.67"),  # the float 2.675 is 2.67499999999999982...
        (0.015, "0.015", "below", "0.01"),  # 0.01499999999999999944...
        (10.005, "10.005", "above", "10.01"),  # 10.00500000000000078...
        (1.005, "1.005", "below", "1.00"),  # 1.00499999999999989...
    ],
)
def test_half_even_rounding_of_the_exact_binary_value(
    value: float, half: str, side: str, expected: str
) -> None:
    exact, tie = Decimal(value), Decimal(half)  # Decimal(float) is the exact binary value
    assert {"exact": exact == tie, "above": exact > tie, "below": exact < tie}[side]
    got = priced_as_is(value)
    assert got == Decimal(expected)
    assert str(got) == expected


def test_rounding_to_other_minor_units() -> None:
    # Zero digits (e.g. JPY): 2.5 and 3.5 are exact binary halves.
    assert priced_as_is(2.5, digits=0) == Decimal("2")
    assert priced_as_is(3.5, digits=0) == Decimal("4")
    # Three digits (e.g. KWD): 0.0625 is an exact binary half of a mil.
    assert priced_as_is(0.0625, digits=3) == Decimal("0.062")


@given(
    mean=st.floats(0.0, 1e7),
    variance=st.floats(0.0, 1e9),
    principle=st.sampled_from(["expected_value", "standard_deviation", "variance"]),
    loading=st.floats(0.0, 2.0),
    expense_ratio=st.floats(0.0, 0.9),
)
def test_breakdown_adds_up_exactly(
    mean: float, variance: float, principle: str, loading: float, expense_ratio: float
) -> None:
    chosen = cast(PremiumPrinciple, principle)
    moments = LossMoments(mean=mean, variance=variance)
    got = price(
        moments, principle=chosen, loading=loading, expense_ratio=expense_ratio, currency="USD"
    )
    assert got.pure_premium + got.risk_loading + got.expense_loading == got.gross_premium
    for part in (got.pure_premium, got.risk_loading, got.expense_loading, got.gross_premium):
        assert part.as_tuple().exponent == -2  # cents, nothing finer
    # Each figure is within one cent of its unrounded value (half a cent for the rounded ones).
    premium = {
        "expected_value": (1 + loading) * mean,
        "standard_deviation": mean + loading * math.sqrt(variance),
        "variance": mean + loading * variance,
    }[principle]
    gross = premium / (1 - expense_ratio)
    # Float slack: the test's own premium may differ from the module's in the last ulp.
    slack = Decimal(4e-16 * max(1.0, gross))
    assert abs(got.pure_premium - Decimal(mean)) <= CENT / 2 + slack
    assert abs(got.gross_premium - Decimal(gross)) <= CENT / 2 + slack
    assert abs(got.risk_loading - Decimal(premium - mean)) <= CENT + slack
    assert abs(got.expense_loading - Decimal(gross - premium)) <= CENT + slack


def test_a_huge_premium_is_priced_or_rejected_as_a_model_error() -> None:
    # 1e27 is finite and passes every check; the default decimal context (28 digits) cannot
    # hold it to the cent. Either the exact rounded figure or a domain error, never another
    # exception (the service maps only ModelError to a problem response).
    huge = LossMoments(mean=1e27, variance=0.0)
    try:
        got = price(
            huge, principle="expected_value", loading=0.0, expense_ratio=0.0, currency="EUR"
        )
    except ModelError:
        return
    assert got.gross_premium == Decimal(int(1e27))  # the float's exact value, 10^27 + 13287555072
    assert got.gross_premium.as_tuple().exponent == -2


def test_same_inputs_give_the_same_quote() -> None:
    def quote() -> tuple[Decimal, Decimal, Decimal, Decimal]:
        frequency = claim_frequency(TRAFFIC, driving_hours_per_year=412.5, claims_per_crash=0.8)
        moments = compound_poisson_moments(
            frequency.expected_claims_per_year, severity_mean=4321.09, severity_cv=1.3
        )
        got = price(moments, principle="variance", loading=1e-4, expense_ratio=0.27, currency="GBP")
        return got.pure_premium, got.risk_loading, got.expense_loading, got.gross_premium

    first, second = quote(), quote()
    assert first == second
    assert [str(x) for x in first] == [str(x) for x in second]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"expense_ratio": 1.0}, "expense_ratio"),
        ({"expense_ratio": -0.1}, "expense_ratio"),
        ({"expense_ratio": math.nan}, "expense_ratio"),
        ({"expense_ratio": 0.1, "loading": -1.0}, "loading"),
        ({"expense_ratio": 0.1, "minor_unit_digits": 5}, "minor_unit_digits"),
        ({"expense_ratio": 0.1, "minor_unit_digits": -1}, "minor_unit_digits"),
    ],
)
def test_price_rejects_bad_inputs(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        price(
            MOMENTS,
            principle="expected_value",
            loading=kwargs.get("loading", 0.1),
            expense_ratio=kwargs["expense_ratio"],
            currency="EUR",
            minor_unit_digits=int(kwargs.get("minor_unit_digits", 2)),
        )
    assert raised.value.field == field
