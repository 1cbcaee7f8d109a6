"""From the chain to a premium (docs/model.md, section 8).

Frequency. Over a traffic profile of items j with shares s_j (fractions of trips, summing to
1), each with its accident probability per trip h_j(0) and expected trip length L_j,

    lambda = kappa * trips_per_year * sum_j s_j h_j(0),

with kappa the claims per crash (calibration, default 1); a calibration's elastic fit
(docs/model.md, section 11) raises each h_j(0) to its b. An exposure in driving hours becomes
trips through the share-weighted expected trip length: trips = hours * 3600 / sum_j s_j L_j.

Aggregate loss. Compound Poisson with claim severity of mean mu and coefficient of variation cv:
E[S] = lambda mu and Var[S] = lambda mu^2 (1 + cv^2). When lambda itself is uncertain (the
posterior of a vehicle's parameters, docs/model.md, section 10), S is a mixed compound Poisson and
the law of total variance adds the spread of lambda:

    Var[S] = E[lambda] mu^2 (1 + cv^2) + Var[lambda] mu^2.

Premium principles. expected_value: (1 + theta) E[S]; standard_deviation: E[S] + theta sd(S);
variance: E[S] + theta Var(S). Gross = risk premium / (1 - expense_ratio).

Money. Everything is computed in float64 and turned into Decimal only at the end, rounded half
to even to the currency's minor unit. The breakdown is rounded so that it adds up exactly:
pure premium + risk loading + expense loading = gross premium, each within one minor unit of its
unrounded value.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Context, Decimal
from typing import Literal

from models.errors import InvalidParameterError

PremiumPrinciple = Literal["expected_value", "standard_deviation", "variance"]

#: Shares of a traffic profile must sum to 1 within this.
SHARE_TOLERANCE = 1e-9

SECONDS_PER_HOUR = 3600.0

_MONEY_DIGITS = 320


def _require(name: str, value: float, *, low: float = 0.0, high: float = math.inf) -> float:
    value = float(value)
    if not (math.isfinite(value) and low <= value <= high):
        bounds = f"in [{low}, {high}]" if math.isfinite(high) else f">= {low}"
        raise InvalidParameterError(name, value, f"must be a finite number {bounds}")
    return value


@dataclass(frozen=True, slots=True)
class TrafficExposure:
    """One item of a traffic profile with what the chain says about it."""

    share: float
    """Fraction of trips driven in this traffic."""
    accident_probability: float
    """h(0) at this traffic's p0."""
    expected_trip_s: float
    """Expected trip length from state 0 at this traffic, seconds."""


@dataclass(frozen=True, slots=True)
class ClaimFrequency:
    """Expected claims per year and the exposure behind them."""

    trips_per_year: float
    accidents_per_trip: float
    """sum_j s_j h_j(0)."""
    claims_per_crash: float
    expected_claims_per_year: float


def claim_frequency(
    traffic: Sequence[TrafficExposure],
    *,
    trips_per_year: float | None = None,
    driving_hours_per_year: float | None = None,
    claims_per_crash: float = 1.0,
) -> ClaimFrequency:
    """lambda = kappa * trips per year * sum_j s_j h_j(0); give trips or driving hours."""
    if not traffic:
        raise InvalidParameterError("traffic", [], "needs at least one item")
    for index, item in enumerate(traffic):
        _require(f"traffic[{index}].share", item.share, high=1.0)
        _require(f"traffic[{index}].accident_probability", item.accident_probability, high=1.0)
    total_share = math.fsum(item.share for item in traffic)
    if abs(total_share - 1.0) > SHARE_TOLERANCE:
        raise InvalidParameterError("traffic", total_share, "shares must sum to 1")
    kappa = _require("claims_per_crash", claims_per_crash)
    if (trips_per_year is None) == (driving_hours_per_year is None):
        raise InvalidParameterError(
            "exposure", None, "give exactly one of trips_per_year and driving_hours_per_year"
        )
    if trips_per_year is not None:
        trips = _require("trips_per_year", trips_per_year)
    else:
        hours = _require("driving_hours_per_year", driving_hours_per_year)  # type: ignore[arg-type]
        for index, item in enumerate(traffic):
            _require(f"traffic[{index}].expected_trip_s", item.expected_trip_s)
        mean_trip_s = math.fsum(item.share * item.expected_trip_s for item in traffic)
        trips = trips_from_hours(hours, mean_trip_s, field="driving_hours_per_year")
    per_trip = math.fsum(item.share * item.accident_probability for item in traffic)
    return ClaimFrequency(
        trips_per_year=trips,
        accidents_per_trip=per_trip,
        claims_per_crash=kappa,
        expected_claims_per_year=kappa * trips * per_trip,
    )


def calibrated_claim_frequency(
    traffic: Sequence[TrafficExposure],
    *,
    kappa: float,
    b: float = 1.0,
    trips_per_year: float | None = None,
    driving_hours_per_year: float | None = None,
) -> ClaimFrequency:
    """The expected claims of a quote under a calibration (docs/model.md, section 11):

        lambda = kappa x trips x sum_j s_j h_j^b,

    b = 1 under the proportional model (then exactly `claim_frequency` with
    claims_per_crash = kappa), the elastic fit's b under the elastic one, with h_j the same
    point estimate the calibration regressed on. Inputs are checked as `claim_frequency` checks
    them. With b != 1 the result's `accidents_per_trip` is sum_j s_j h_j^b, the elastic
    model's exposure index rather than a probability. b < 0 would price the safer vehicles
    higher and is refused."""
    if not (math.isfinite(b) and b >= 0.0):
        raise InvalidParameterError("b", b, "must be a finite number >= 0")
    frequency = claim_frequency(
        traffic,
        trips_per_year=trips_per_year,
        driving_hours_per_year=driving_hours_per_year,
        claims_per_crash=kappa,
    )
    if b == 1.0:
        return frequency
    elastic = [
        dataclasses.replace(item, accident_probability=item.accident_probability**b)
        for item in traffic
    ]
    return claim_frequency(
        elastic,
        trips_per_year=trips_per_year,
        driving_hours_per_year=driving_hours_per_year,
        claims_per_crash=kappa,
    )


def trips_from_hours(hours: float, mean_trip_s: float, *, field: str) -> float:
    """Driving hours as trips: hours * 3600 / the expected trip length (s); a length that is
    not finite and > 0 is an InvalidParameterError naming `field`."""
    if not (math.isfinite(mean_trip_s) and mean_trip_s > 0.0):
        raise InvalidParameterError(
            field,
            hours,
            f"cannot be turned into trips: the expected trip length is {mean_trip_s} s",
        )
    return hours * SECONDS_PER_HOUR / mean_trip_s


@dataclass(frozen=True, slots=True)
class LossMoments:
    """Mean and variance of the compound Poisson aggregate loss S."""

    mean: float
    variance: float

    @property
    def standard_deviation(self) -> float:
        """sd(S)."""
        return math.sqrt(self.variance)


def compound_poisson_moments(
    expected_claims: float,
    *,
    severity_mean: float,
    severity_cv: float,
    claims_variance: float = 0.0,
) -> LossMoments:
    """E[S] = E[lambda] mu and Var[S] = E[lambda] mu^2 (1 + cv^2) + Var[lambda] mu^2, with
    `expected_claims` E[lambda] and `claims_variance` Var[lambda] (0: lambda known, the plain
    compound Poisson)."""
    lam = _require("expected_claims_per_year", expected_claims)
    spread = _require("claims_variance", claims_variance)
    mu = _require("severity.mean", severity_mean)
    cv = _require("severity.cv", severity_cv)
    moments = LossMoments(
        mean=lam * mu, variance=lam * mu * mu * (1.0 + cv * cv) + spread * mu * mu
    )
    if not (math.isfinite(moments.mean) and math.isfinite(moments.variance)):
        raise InvalidParameterError(
            "severity", (lam, mu, cv), "the aggregate loss's moments overflow float64"
        )
    return moments


def risk_premium(moments: LossMoments, *, principle: PremiumPrinciple, loading: float) -> float:
    """The premium before expenses under one of the three principles, with loading theta."""
    theta = _require("loading", loading)
    if principle == "expected_value":
        return (1.0 + theta) * moments.mean
    if principle == "standard_deviation":
        return moments.mean + theta * moments.standard_deviation
    if principle == "variance":
        return moments.mean + theta * moments.variance
    raise InvalidParameterError(
        "principle", principle, "must be expected_value, standard_deviation or variance"
    )


#: Enough digits for any finite float to the minor unit (float64 tops out near 1.8e308).
_MONEY_CONTEXT = Context(prec=_MONEY_DIGITS, rounding=ROUND_HALF_EVEN)


def to_money(value: float, minor_unit_digits: int) -> Decimal:
    """A finite float as money: its exact binary value rounded half to even to the minor
    unit (10^-minor_unit_digits)."""
    if not 0 <= minor_unit_digits <= 4:
        raise InvalidParameterError("minor_unit_digits", minor_unit_digits, "must lie in 0..4")
    if not math.isfinite(value):
        raise InvalidParameterError("value", value, "money must be finite")
    return Decimal(value).quantize(Decimal(1).scaleb(-minor_unit_digits), context=_MONEY_CONTEXT)


@dataclass(frozen=True, slots=True)
class PremiumBreakdown:
    """A premium in money, rounded half-even to the minor unit; the parts add up to gross."""

    currency: str
    pure_premium: Decimal
    """E[S]."""
    risk_loading: Decimal
    """Risk premium minus E[S]."""
    expense_loading: Decimal
    """Gross minus risk premium."""
    gross_premium: Decimal


def price(
    moments: LossMoments,
    *,
    principle: PremiumPrinciple,
    loading: float,
    expense_ratio: float,
    currency: str,
    minor_unit_digits: int = 2,
) -> PremiumBreakdown:
    """Gross = risk premium / (1 - expense_ratio), in Decimal money."""
    ratio = _require("expense_ratio", expense_ratio, high=1.0)
    if ratio >= 1.0:
        raise InvalidParameterError("expense_ratio", ratio, "must be below 1")
    if not 0 <= minor_unit_digits <= 4:
        raise InvalidParameterError("minor_unit_digits", minor_unit_digits, "must lie in 0..4")
    premium = risk_premium(moments, principle=principle, loading=loading)
    gross = premium / (1.0 - ratio)
    if not math.isfinite(gross):
        raise InvalidParameterError("loading", loading, f"the premium overflows float64 ({gross})")
    pure, risk, total = (
        to_money(value, minor_unit_digits) for value in (moments.mean, premium, gross)
    )
    return PremiumBreakdown(
        currency=currency,
        pure_premium=pure,
        risk_loading=risk - pure,
        expense_loading=total - risk,
        gross_premium=total,
    )
