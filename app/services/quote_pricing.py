"""A quote's figures from a profile, the tenant's active prior and calibration, and the request
(pure: nothing is read or stored here). docs/model.md, sections 8, 10 and 11.

The frequency basis is the vehicle's MLE (`mle`) or E[h0] under its posterior given the active
prior (`posterior_mean`). On the posterior the quote also gets its band (seeded draws: the same
versions give the same band) and its loadings include the parameters' uncertainty (the mixed
compound Poisson). A calibration, when the tenant has one active, supplies kappa and severity
and, for its elastic model, the exponent b of h0. Every quote explains itself: each traffic
item's share of the claims, the elasticities at the point estimate, and two what-ifs on alpha.

The expensive parts are memoised where they are computed: the chain at a point
(`chain_figures`), the posterior's integrals and band (`posteriors`, per prior, vehicle,
profile version, state space, densities, shares and overrides) and the elasticities (here), so
a repeated quote costs no new integration.
"""

from __future__ import annotations

import copy
import hashlib
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from app.db.base import utc_now
from app.errors import FieldIssue, InvalidInputError, NotPriceableError, ServiceError
from app.schemas.calibrations import CalibrationOut
from app.schemas.common import ModelFamily, finite_or_none
from app.schemas.priors import PriorOut
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import (
    MINOR_UNIT_DIGITS,
    Elasticities,
    MoneyQuantiles,
    Quantiles,
    QuoteBand,
    QuoteCredibility,
    QuoteExplanation,
    QuotePreview,
    QuoteRequest,
    RowParameters,
    Severity,
    TrafficResult,
)
from app.services.chain_figures import exit_figures, space_for
from app.services.field_errors import fields_under
from app.services.memo import Memo, memoised
from app.services.per_state_pricing import (
    PerStatePoint,
    per_state_figures,
    per_state_point,
    refuse_overrides,
)
from app.services.posteriors import posterior_figures, profile_credibility
from app.services.priors import serves
from app.services.stored_profiles import p0_model_from
from models import (
    MODEL_VERSION,
    BetaPrior,
    PremiumBreakdown,
    StateSpace,
    TrafficExposure,
    calibrated_claim_frequency,
    compound_poisson_moments,
    h0_elasticities_over_p0,
    price,
    product_median,
    to_money,
)

Basis = Literal["posterior_mean", "mle"]


@dataclass(frozen=True, slots=True)
class PricingContext:
    """What a quote is priced with besides its profile: the tenant and what it has active."""

    tenant_id: int
    prior: PriorOut | None
    calibration: CalibrationOut | None
    model_family: ModelFamily = "paper"


@dataclass(frozen=True, slots=True)
class _Point:
    """A point of the parameters: the MLE, or the posterior's means."""

    alpha: float
    beta: float
    p3: float
    p0: tuple[float, ...]  # per traffic item


@dataclass(frozen=True, slots=True)
class _Frequency:
    """What the basis says per trip, per traffic item, before exposure and money."""

    h: tuple[float, ...]
    """h_j: h0 at the point (mle), or E[h0] under the posterior (posterior_mean)."""
    trip_s: tuple[float, ...]
    """Expected trip length at the point, seconds."""
    point: _Point
    accidents_variance: float
    """Var[sum_j s_j h_j^b] under the posterior (0 on the MLE)."""
    band: tuple[float, float, float] | None
    """The 5%, 50% and 95% points of sum_j s_j h_j^b under the posterior."""
    draws: int
    rejected_draws: int
    numerical_error: float
    rows: PerStatePoint | None = None
    """The per_state family's rows (None: the paper family, whose point is `point`)."""


def _missing_parameters(profile: ProfileOut, request: QuoteRequest, *, overridable: bool) -> None:
    """On the MLE, what the data do not determine is a 422 unless an override supplies it
    (the fit's list, `RiskFit.unidentifiable_parameters`, is stored with the profile)."""
    overrides = request.overrides
    missing = [
        name
        for name in profile.unidentifiable_parameters
        if not (name == "alpha" and overrides and overrides.alpha is not None)
        and not (name == "beta" and overrides and overrides.beta is not None)
    ]
    if missing:
        raise NotPriceableError(
            f"profile {profile.version} of {profile.vehicle_id!r} does not determine "
            f"{', '.join(missing)}: post more data, activate a fleet prior"
            + (
                " or give overrides.alpha and overrides.beta"
                if "alpha" in missing and overridable
                else ""
            ),
            [
                FieldIssue(
                    f"overrides.{name}"
                    if name in ("alpha", "beta") and overridable
                    else "vehicle_id",
                    f"{name} is not identifiable from the vehicle's data",
                )
                for name in missing
            ],
        )


def _refuse_no_accident(
    profile: ProfileOut, request: QuoteRequest, frequency: _Frequency, shares: list[float]
) -> None:
    """On the MLE, a vehicle whose chain reaches no accident (h0 = 0 in every traffic item
    driven: its data never moved toward the crash state) would be priced at 0, and no premium
    is 0: a 422 naming the vehicle. An active prior prices it (E[h0] > 0 on the posterior)."""
    if any(share > 0 and h > 0 for share, h in zip(shares, frequency.h, strict=True)):
        return
    given = " with the overrides given" if request.overrides is not None else ""
    raise NotPriceableError(
        f"profile {profile.version} of {profile.vehicle_id!r} has h0 = 0 on the mle "
        f"basis{given}: its data show no error leading toward a crash, so its MLE expects no "
        "accident and the premium would be 0; activate a fleet or manual prior to price it "
        "on posterior_mean, or post more data",
        [FieldIssue("vehicle_id", "h0 is 0 on the mle basis: the data show no error")],
    )


def _mle_frequency(
    profile: ProfileOut,
    space: StateSpace,
    densities: list[float | None],
    *,
    alpha: float | None,
    beta: float | None,
    overrides_field: str,
) -> _Frequency:
    """h0 at the vehicle's MLE (with any override), per traffic item; a chain the parameters
    cannot make is an error under `overrides_field`."""
    alpha = profile.alpha if alpha is None else alpha
    beta = profile.beta if beta is None else beta
    # `_missing_parameters` said so:
    assert alpha is not None
    assert beta is not None
    assert profile.p3 is not None
    assert profile.p0_model is not None
    p0_model = p0_model_from(profile.p0_model)
    p0s, hs, trips = [], [], []
    for index, density in enumerate(densities):
        with fields_under(f"traffic[{index}]" if density is not None else ""):
            p0 = p0_model.p0(density)
        with fields_under(overrides_field):
            h0, trip_s = exit_figures(space, alpha, beta, p0, profile.p3)
        p0s.append(p0)
        hs.append(h0)
        trips.append(trip_s)
    return _Frequency(
        h=tuple(hs),
        trip_s=tuple(trips),
        point=_Point(alpha, beta, profile.p3, tuple(p0s)),
        accidents_variance=0.0,
        band=None,
        draws=0,
        rejected_draws=0,
        numerical_error=0.0,
    )


def _basis(profile: ProfileOut | None, request: QuoteRequest, prior: PriorOut | None) -> Basis:
    """The basis asked for, or the default: the posterior where the active prior serves the
    vehicle (a new vehicle has only that), else the MLE."""
    serving = prior is not None and (profile is None or serves(prior, profile))
    asked = request.pricing.basis
    if asked == "posterior_mean" and not serving:
        reason = (
            "the tenant has no active prior"
            if prior is None
            else "the active prior was made under another state space than the vehicle's"
        )
        raise InvalidInputError(
            f"pricing.basis: posterior_mean needs a prior: {reason}",
            [FieldIssue("pricing.basis", reason)],
        )
    if asked == "mle" and profile is None:
        raise InvalidInputError(
            "pricing.basis: a new vehicle has no data, hence no MLE: price it at the prior",
            [FieldIssue("pricing.basis", "a new vehicle has no MLE")],
        )
    if asked is not None:
        return asked
    return "posterior_mean" if serving else "mle"


def _seed(context: PricingContext, vehicle_id: str, profile: ProfileOut | None) -> tuple[int, ...]:
    """The band's seed material (docs/model.md, section 10, The band): tenant, vehicle, profile
    version, prior version."""
    assert context.prior is not None
    digest = hashlib.sha256(vehicle_id.encode("utf-8")).digest()
    vehicle_words = tuple(int.from_bytes(digest[i : i + 4], "little") for i in range(0, 16, 4))
    version = profile.version if profile is not None else 0
    return (context.tenant_id, *vehicle_words, version, context.prior.version)


@dataclass(frozen=True, slots=True)
class _Terms:
    """kappa, the exponent b of h0 and the severity a quote uses: the request's own, else the
    active calibration's (docs/model.md, section 11), else kappa 1 and b 1 (severity has no
    default). kappa and b are a ratio and an exponent, the same in every currency; the
    calibration's severity is used only for a quote in its currency (section 11, "Currency")."""

    claims_per_crash: float
    b: float
    severity: Severity


def _terms(request: QuoteRequest, calibration: CalibrationOut | None) -> _Terms:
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
            # kappa is claims per chain accident, a ratio of counts, so it holds in any
            # currency; the severity is money in the calibration's currency only.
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
    return _Terms(1.0 if kappa is None else kappa, b, severity)


@dataclass(frozen=True, slots=True)
class _Priced:
    """A frequency turned into money."""

    trips_per_year: float
    accidents_per_trip: float
    expected_claims_per_year: float
    loss_mean: float
    loss_sd: float
    money: PremiumBreakdown


def _priced(
    frequency: _Frequency, shares: list[float], request: QuoteRequest, terms: _Terms
) -> _Priced:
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
            claims_variance=scale * scale * frequency.accidents_variance,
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
    return _Priced(
        trips_per_year=claims.trips_per_year,
        accidents_per_trip=claims.accidents_per_trip,
        expected_claims_per_year=claims.expected_claims_per_year,
        loss_mean=moments.mean,
        loss_sd=moments.standard_deviation,
        money=money,
    )


def _frequency(
    profile: ProfileOut | None,
    request: QuoteRequest,
    context: PricingContext,
    basis: Basis,
    space: StateSpace,
    *,
    alpha: float | None,
    beta: float | None,
    b: float,
    band: bool,
    alpha_scale: float = 1.0,
) -> _Frequency:
    """The basis's frequency per traffic item, with alpha or beta fixed where given, or alpha
    scaled (on the MLE: its point; on the posterior: wherever the posterior puts it)."""
    items = request.traffic or []
    densities: list[float | None] = [item.density for item in items] or [None]
    # As before posteriors existed: a model error is the overrides' only where there are some.
    overrides_field = "overrides" if request.overrides else ""
    per_state = context.model_family == "per_state"
    if per_state and basis == "mle":
        return _per_state_mle_frequency(profile, space, densities, alpha_scale=alpha_scale)
    if basis == "mle":
        assert profile is not None
        if alpha_scale != 1.0:
            point = profile.alpha if alpha is None else alpha
            assert point is not None  # `_missing_parameters` said so
            alpha = alpha_scale * point
        return _mle_frequency(
            profile, space, densities, alpha=alpha, beta=beta, overrides_field=overrides_field
        )
    assert context.prior is not None
    shares = [item.share for item in items] or [1.0]
    with fields_under(overrides_field):
        figures = posterior_figures(
            profile,
            context.prior,
            space,
            densities,
            shares,
            alpha=alpha,
            beta=beta,
            alpha_scale=alpha_scale,
            seed=_seed(context, request.vehicle_id, profile) if band else None,
            family=context.model_family,
        )
        rows = None
        if per_state:
            rows = per_state_point(
                profile, context.prior, space, densities, alpha_scale=alpha_scale
            )
            trip_s = tuple(
                per_state_figures(space, rows.alpha, rows.beta, p0, rows.p3)[1] for p0 in rows.p0
            )
        else:
            trip_s = tuple(
                exit_figures(space, figures.alpha, figures.beta, p0, figures.p3)[1]
                for p0 in figures.p0
            )
    frequency, drawn = figures.frequency, figures.band
    h = tuple(float(value) for value in frequency.item_means)
    # The elastic model prices sum_j s_j E[h_j]^b (docs/model.md, section 11); its spread and
    # band are carried through to first order: Var(X_b) ~ b^2 (X_b / X)^2 Var(X), quantiles
    # q -> X_b (q / X)^b, both exact for one traffic item (a monotone transform of it) and for
    # b = 1.
    mean = frequency.mean
    mean_b = math.fsum(share * value**b for share, value in zip(shares, h, strict=True))
    ratio = mean_b / mean if mean > 0 else 0.0
    return _Frequency(
        h=h,
        trip_s=trip_s,
        point=_Point(figures.alpha, figures.beta, figures.p3, figures.p0),
        accidents_variance=frequency.variance if b == 1 else (b * ratio) ** 2 * frequency.variance,
        band=(
            None
            if drawn is None
            else tuple(  # type: ignore[arg-type]
                q if b == 1 else (mean_b * (q / mean) ** b if mean > 0 else 0.0)
                for q in (drawn.q05, drawn.q50, drawn.q95)
            )
        ),
        draws=drawn.n_draws if drawn is not None else 0,
        rejected_draws=drawn.n_rejected if drawn is not None else 0,
        numerical_error=frequency.relative_error,
        rows=rows,
    )


def _per_state_mle_frequency(
    profile: ProfileOut | None,
    space: StateSpace,
    densities: list[float | None],
    *,
    alpha_scale: float,
) -> _Frequency:
    """h0 of the per_state chain at the rows' MLE, per traffic item (`per_state_pricing`)."""
    rows = per_state_point(profile, None, space, densities, alpha_scale=alpha_scale)
    hs, trips = [], []
    for p0 in rows.p0:
        h0, trip_s = per_state_figures(space, rows.alpha, rows.beta, p0, rows.p3)
        hs.append(h0)
        trips.append(trip_s)
    nan = math.nan
    return _Frequency(
        h=tuple(hs),
        trip_s=tuple(trips),
        point=_Point(nan, nan, rows.p3, rows.p0),
        accidents_variance=0.0,
        band=None,
        draws=0,
        rejected_draws=0,
        numerical_error=0.0,
        rows=rows,
    )


def _overrides(request: QuoteRequest) -> tuple[float | None, float | None]:
    overrides = request.overrides
    if overrides is None:
        return None, None
    return overrides.alpha, overrides.beta


#: Priced quotes by everything they depend on: a quote is a pure function of its profile, its
#: request and what the tenant has active, so the same request again (a retry, a quoting
#: system's refresh) costs a lookup. The profile is named by vehicle, version and fitting
#: time, the request by its JSON. A refusal (a `ServiceError`: an override no point of the
#: posterior meets, a vehicle that is not priceable) is as much a function of them and is
#: held too, so that a quote priced in a thread (`posteriors.OffTheLoop`) leaves its outcome,
#: whichever it is, for the event loop to answer with (without its traceback, whose frames
#: would keep the request's objects alive).
_QUOTES: Memo[tuple[Any, ...], QuotePreview | ServiceError] = Memo("quote_previews")


def quote_key(
    profile: ProfileOut | None, request: QuoteRequest, context: PricingContext
) -> tuple[Any, ...]:
    """Everything a quote's figures depend on (what `compute_quote` memoises them by)."""
    calibration = context.calibration
    return (
        context.tenant_id,
        None if context.prior is None else context.prior.prior_id,
        None if calibration is None else (calibration.calibration_id, calibration.stale),
        None if profile is None else (profile.vehicle_id, profile.version, profile.fitted_at),
        context.model_family,
        request.model_dump_json(),
    )


def compute_quote(
    profile: ProfileOut | None, request: QuoteRequest, context: PricingContext
) -> QuotePreview:
    """The quote's figures from a profile (None: a new vehicle, priced at the prior), the
    request and what the tenant has active (pure: nothing stored; memoised, refusals too)."""

    def outcome() -> QuotePreview | ServiceError:
        try:
            return _compute_quote(profile, request, context)
        except ServiceError as exc:
            return exc.with_traceback(None)

    found = _QUOTES.get(quote_key(profile, request, context), outcome)
    if isinstance(found, ServiceError):
        raise copy.copy(found)  # each request its own (and its own traceback)
    return found.model_copy(update={"created_at": utc_now()})


def _compute_quote(
    profile: ProfileOut | None, request: QuoteRequest, context: PricingContext
) -> QuotePreview:
    per_state = context.model_family == "per_state"
    if per_state:
        refuse_overrides(request)
    basis = _basis(profile, request, context.prior)
    if basis == "mle":
        assert profile is not None
        _missing_parameters(profile, request, overridable=not per_state)
    config = profile.config if profile is not None else context.prior.config  # type: ignore[union-attr]
    space = space_for(config, request)
    terms = _terms(request, context.calibration)
    items = request.traffic or []
    shares = [item.share for item in items] or [1.0]
    alpha, beta = _overrides(request)
    frequency = _frequency(
        profile, request, context, basis, space, alpha=alpha, beta=beta, b=terms.b, band=True
    )
    if basis == "mle":
        assert profile is not None
        _refuse_no_accident(profile, request, frequency, shares)
    priced = _priced(frequency, shares, request, terms)
    digits = MINOR_UNIT_DIGITS[request.currency]

    def what_if(*, new_alpha: float | None = None, scale: float = 1.0) -> str | None:
        """The gross premium with alpha at `new_alpha`, or scaled by `scale`, beta kept; None
        where that makes no chain (alpha + beta > 1 at the MLE's beta)."""
        try:
            changed = _frequency(
                profile,
                request,
                context,
                basis,
                space,
                alpha=alpha if new_alpha is None else new_alpha,
                beta=beta,
                b=terms.b,
                band=False,
                alpha_scale=scale,
            )
            return str(_priced(changed, shares, request, terms).money.gross_premium)
        except InvalidInputError:
            return None

    prior = context.prior
    reference = (
        profile.p0_model.reference_density_veh_per_km
        if profile is not None and profile.p0_model is not None
        else None
    )
    results = [
        TrafficResult(
            share=share,
            density_veh_per_km=(item.density if item is not None else reference),
            p0=p0,
            h0=h,
            expected_trip_s=finite_or_none(trip_s),
        )
        for share, item, p0, h, trip_s in zip(
            shares,
            items or [None],  # type: ignore[list-item]  # no traffic: the reference density
            frequency.point.p0,
            frequency.h,
            frequency.trip_s,
            strict=True,
        )
    ]
    band = None
    if frequency.band is not None:
        scale = terms.claims_per_crash * priced.trips_per_year
        claims = [scale * q for q in frequency.band]
        pure = [str(to_money(c * terms.severity.mean, digits)) for c in claims]
        band = QuoteBand(
            expected_claims_per_year=Quantiles(q05=claims[0], q50=claims[1], q95=claims[2]),
            pure_premium=MoneyQuantiles(q05=pure[0], q50=pure[1], q95=pure[2]),
            draws=frequency.draws,
            rejected_draws=frequency.rejected_draws,
        )
    return QuotePreview(
        vehicle_id=request.vehicle_id,
        profile_version=profile.version if profile is not None else None,
        model_version=MODEL_VERSION,
        created_at=utc_now(),
        currency=request.currency,
        exposure=request.exposure,
        traffic=request.traffic,
        severity=terms.severity,
        pricing=request.pricing.model_copy(
            update={"claims_per_crash": terms.claims_per_crash, "basis": basis}
        ),
        overrides=request.overrides,
        trips_per_year=priced.trips_per_year,
        accidents_per_trip=priced.accidents_per_trip,
        expected_claims_per_year=priced.expected_claims_per_year,
        aggregate_loss_mean=priced.loss_mean,
        aggregate_loss_sd=priced.loss_sd,
        traffic_results=results,
        pure_premium=str(priced.money.pure_premium),
        risk_loading=str(priced.money.risk_loading),
        expense_loading=str(priced.money.expense_loading),
        gross_premium=str(priced.money.gross_premium),
        basis=basis,
        prior_id=prior.prior_id if basis == "posterior_mean" and prior is not None else None,
        calibration_id=(
            context.calibration.calibration_id if context.calibration is not None else None
        ),
        calibration_stale=context.calibration is not None and context.calibration.stale,
        model_family=context.model_family,
        credibility=(
            _credibility(profile, prior, frequency, context.model_family, space)
            if basis == "posterior_mean"
            else None
        ),
        band=band,
        row_parameters=(
            None
            if frequency.rows is None
            else RowParameters(
                alpha=list(frequency.rows.alpha),
                beta=list(frequency.rows.beta),
                shrunk=frequency.rows.shrunk,
            )
        ),
        explanation=QuoteExplanation(
            traffic_shares_of_claims=_shares_of_claims(shares, frequency.h, terms.b),
            elasticities=(
                _elasticities(space, shares, frequency, terms.b)
                if not per_state
                else Elasticities(alpha=None, beta=None, p0=None, p3=None)
            ),
            gross_premium_alpha_at_prior_median=(
                what_if(new_alpha=_prior_alpha_median(prior))
                if prior is not None and not per_state
                else None
            ),
            gross_premium_alpha_halved=(
                what_if(new_alpha=alpha / 2) if alpha is not None else what_if(scale=0.5)
            ),
        ),
    )


def _shares_of_claims(shares: list[float], h: tuple[float, ...], b: float) -> list[float]:
    """s_j h_j^b / sum_k s_k h_k^b: each traffic item's share of the claims (all 0 when no
    claim is expected)."""
    parts = [share * value**b for share, value in zip(shares, h, strict=True)]
    total = math.fsum(parts)
    return [part / total if total > 0 else 0.0 for part in parts]


@memoised
def _point_elasticities(
    space: StateSpace, alpha: float, beta: float, p3: float, p0: tuple[float, ...]
) -> tuple[tuple[float, ...], ...]:
    """Per traffic item (alpha, beta, p0, p3) elasticities of h0 at the point (memoised)."""
    found = h0_elasticities_over_p0(space, np.array(p0), alpha=alpha, beta=beta, p3=p3)
    return tuple(
        tuple(float(value) for value in values)
        for values in zip(found.alpha, found.beta, found.p0, found.p3, strict=True)
    )


def _elasticities(
    space: StateSpace, shares: list[float], frequency: _Frequency, b: float
) -> Elasticities:
    """d log(sum_j s_j h_j^b) / d log(parameter) at the point estimate: the items' exact
    elasticities of h0 (models.sensitivity), weighted by their shares of the claims and
    times b. Null where no claim is expected."""
    point = frequency.point
    weights = _shares_of_claims(shares, frequency.h, b)
    if not any(weights):
        return Elasticities(alpha=None, beta=None, p0=None, p3=None)
    per_item = _point_elasticities(space, point.alpha, point.beta, point.p3, point.p0)
    combined = [
        b * math.fsum(weight * item[k] for weight, item in zip(weights, per_item, strict=True))
        for k in range(4)
    ]
    alpha, beta, p0, p3 = (finite_or_none(value) for value in combined)
    return Elasticities(alpha=alpha, beta=beta, p0=p0, p3=p3)


@memoised
def _alpha_median(gamma: tuple[float, float], theta: tuple[float, float]) -> float:
    return product_median(BetaPrior(*gamma), BetaPrior(*theta))


def _prior_alpha_median(prior: PriorOut) -> float:
    """The median of alpha = gamma theta under the prior (memoised per prior)."""
    return _alpha_median((prior.gamma.a, prior.gamma.b), (prior.theta.a, prior.theta.b))


def _credibility(
    profile: ProfileOut | None,
    prior: PriorOut | None,
    frequency: _Frequency,
    family: ModelFamily,
    space: StateSpace,
) -> QuoteCredibility:
    """Each part's Z, and h0 at the MLE, under the prior and under the posterior at the
    reference density (the profile's block; for the per_state family its own h0 at the MLE
    and under the posterior, the prior's being the same in both families: without data every
    row is the shared point); the error is the largest of the figures'."""
    assert prior is not None
    block = profile_credibility(profile, prior)
    h0_mle, h0_posterior = block.h0_mle, block.h0_posterior_mean
    error = max(block.h0_numerical_error, frequency.numerical_error)
    if family == "per_state":
        figures = posterior_figures(profile, prior, space, [None], [1.0], family="per_state")
        h0_posterior = figures.frequency.mean
        error = max(error, figures.frequency.relative_error)
        h0_mle = None
        if profile is not None and not profile.unidentifiable_parameters:
            point = per_state_point(profile, None, space, [None])
            h0_mle = per_state_figures(space, point.alpha, point.beta, point.p0[0], point.p3)[0]
    return QuoteCredibility(
        z_gamma=block.gamma.z,
        z_theta=block.theta.z,
        z_p3=block.p3.z,
        z_p0=block.p0.z,
        h0_mle=h0_mle,
        h0_prior=block.h0_prior,
        h0_posterior_mean=h0_posterior,
        h0_numerical_error=error,
    )
