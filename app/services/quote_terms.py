"""A quote's terms (kappa, the exponent b of h0 and the severity) and its frequency priced in money
under them (docs/model.md, section 11)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from app.errors import FieldIssue, InvalidInputError
from app.schemas.calibrations import CalibrationOut
from app.schemas.quotes import (
    MINOR_UNIT_DIGITS,
    MoneyQuantiles,
    Quantiles,
    QuoteBand,
    QuoteRequest,
    Severity,
)
from app.services.field_errors import fields_under
from app.services.frequency_basis import Frequency
from models import (
    PremiumBreakdown,
    TrafficExposure,
    calibrated_claim_frequency,
    compound_poisson_moments,
    price,
    to_money,
)


@dataclass(frozen=True, slots=True)
class Terms:
    """kappa, the exponent b of h0 and the severity a quote uses: the request's own, else the
    active calibration's, else kappa 1 and b 1 (severity has no default). kappa and b are a
    ratio and an exponent, the same in every currency; the calibration's severity is used only
    for a quote in its currency (docs/model.md, section 11, "Currency")."""

    claims_per_crash: float
    b: float
    severity: Severity


def quote_terms(request: QuoteRequest, calibration: CalibrationOut | None) -> Terms:
    """The request's terms (a 422 where the severity is neither given nor the calibration's
    in the quote's currency)."""
    kappa = request.pricing.claims_per_crash
    b = 1.0
    if calibration is not None:
        if calibration.model == "elastic":
            b = calibration.elastic.b
            kappa = calibration.elastic.kappa if kappa is None else kappa
        elif kappa is None:
            kappa = calibration.proportional.kappa
    severity = request.severity
    if severity is None:
        if (
            calibration is not None
            and calibration.severity is not None
            and calibration.currency != request.currency
        ):
            reason = (
                f"the active calibration's severity is in {calibration.currency}: give the "
                f"severity in {request.currency}, or quote in {calibration.currency}"
            )
            raise InvalidInputError(
                f"currency: {request.currency} without a severity: {reason}",
                [FieldIssue("currency", reason)],
            )
        if calibration is None or calibration.severity is None:
            reason = (
                "the tenant has no active calibration"
                if calibration is None
                else "the active calibration had no claim amounts"
            )
            raise InvalidInputError(
                f"severity: give the claim severity ({reason} to take it from)",
                [FieldIssue("severity", f"required: {reason}")],
            )
        severity = Severity(mean=calibration.severity.mean, cv=calibration.severity.cv)
    return Terms(1.0 if kappa is None else kappa, b, severity)


@dataclass(frozen=True, slots=True)
class Priced:
    """A frequency turned into money."""

    trips_per_year: float
    accidents_per_trip: float
    expected_claims_per_year: float
    loss_mean: float
    loss_sd: float
    money: PremiumBreakdown


def priced(
    frequency: Frequency, shares: tuple[float, ...], request: QuoteRequest, terms: Terms
) -> Priced:
    """lambda = kappa trips sum_j s_j h_j^b, the (mixed) compound Poisson moments and the
    premium under the request's principle."""
    with fields_under(""):
        claims = calibrated_claim_frequency(
            [
                TrafficExposure(share, h, trip_s)
                for share, h, trip_s in zip(shares, frequency.h, frequency.trip_s, strict=True)
            ],
            kappa=terms.claims_per_crash,
            b=terms.b,
            trips_per_year=request.exposure.trips_per_year,
            driving_hours_per_year=request.exposure.driving_hours_per_year,
        )
        scale = terms.claims_per_crash * claims.trips_per_year
        moments = compound_poisson_moments(
            claims.expected_claims_per_year,
            severity_mean=terms.severity.mean,
            severity_cv=terms.severity.cv,
            claims_variance=scale * scale * _accidents_variance(frequency, shares, terms.b),
        )
    with fields_under("pricing"):
        money = price(
            moments,
            principle=request.pricing.principle,
            loading=request.pricing.loading,
            expense_ratio=request.pricing.expense_ratio,
            currency=request.currency,
            # The schema admits only the table's currencies (see MINOR_UNIT_DIGITS).
            minor_unit_digits=MINOR_UNIT_DIGITS[request.currency],
        )
    return Priced(
        trips_per_year=claims.trips_per_year,
        accidents_per_trip=claims.accidents_per_trip,
        expected_claims_per_year=claims.expected_claims_per_year,
        loss_mean=moments.mean,
        loss_sd=moments.standard_deviation,
        money=money,
    )


def claims_band(
    frequency: Frequency, shares: tuple[float, ...], terms: Terms, priced: Priced, currency: str
) -> QuoteBand | None:
    """The 5%, 50% and 95% points of the claims per year and of the pure premium under the
    posterior (None on the MLE, and for a what-if)."""
    posterior = frequency.posterior
    if posterior is None or posterior.band is None:
        return None
    drawn = posterior.band
    mean, mean_b = _means(frequency, shares, terms.b)
    accidents = [
        q if terms.b == 1 else (mean_b * (q / mean) ** terms.b if mean > 0 else 0.0)
        for q in (drawn.q05, drawn.q50, drawn.q95)
    ]
    scale = terms.claims_per_crash * priced.trips_per_year
    claims = [scale * q for q in accidents]
    digits = MINOR_UNIT_DIGITS[currency]
    pure = [str(to_money(c * terms.severity.mean, digits)) for c in claims]
    return QuoteBand(
        expected_claims_per_year=Quantiles(q05=claims[0], q50=claims[1], q95=claims[2]),
        pure_premium=MoneyQuantiles(q05=pure[0], q50=pure[1], q95=pure[2]),
        draws=drawn.n_draws,
        rejected_draws=drawn.n_rejected,
    )


# The elastic model prices sum_j s_j E[h_j]^b (docs/model.md, section 11); its spread and band
# are carried through to first order: Var(X_b) ~ b^2 (X_b / X)^2 Var(X), quantiles
# q -> X_b (q / X)^b, both exact for one traffic item (a monotone transform of it) and for b = 1.


def _means(frequency: Frequency, shares: tuple[float, ...], b: float) -> tuple[float, float]:
    """X = sum_j s_j E[h_j] under the posterior, and X_b = sum_j s_j E[h_j]^b."""
    assert frequency.posterior is not None
    mean = frequency.posterior.frequency.mean
    return mean, math.fsum(
        share * value**b for share, value in zip(shares, frequency.h, strict=True)
    )


def _accidents_variance(frequency: Frequency, shares: tuple[float, ...], b: float) -> float:
    """Var[sum_j s_j h_j^b] under the posterior (0 on the MLE)."""
    posterior = frequency.posterior
    if posterior is None:
        return 0.0
    if b == 1:
        return posterior.frequency.variance
    mean, mean_b = _means(frequency, shares, b)
    ratio = mean_b / mean if mean > 0 else 0.0
    return (b * ratio) ** 2 * posterior.frequency.variance
