"""A quote's figures assembled from its basis, terms and explanation, memoised by what they
depend on (pure: nothing is read or stored here; docs/model.md, sections 8, 10 and 11)."""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

from app.db.base import utc_now
from app.errors import ServiceError
from app.schemas.calibrations import CalibrationOut
from app.schemas.common import ModelFamily, finite_or_none
from app.schemas.priors import PriorOut
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuotePreview, QuoteRequest, TrafficItem, TrafficResult
from app.services.frequency_basis import Frequency, FrequencyBasis, choose_basis
from app.services.memo import Memo
from app.services.quote_bodies import QuoteBody
from app.services.quote_explanation import explanation
from app.services.quote_terms import claims_band, priced, quote_terms
from models import MODEL_VERSION


@dataclass(frozen=True, slots=True)
class PricingContext:
    """What a quote is priced with besides its profile: the tenant and what it has active."""

    tenant_id: int
    prior: PriorOut | None
    calibration: CalibrationOut | None
    model_family: ModelFamily = "paper"


#: Priced quotes by everything they depend on: a quote is a pure function of its profile, its
#: request and what the tenant has active, so the same request again (a retry, a quoting
#: system's refresh) costs a lookup. The profile is named by vehicle, version and fitting
#: time, the request by its JSON. Each is held as its body (`QuoteBody`: the figures' JSON,
#: which an answer completes with its own time and id), not as the figures' objects. A refusal
#: (a `ServiceError`: an override no point of the posterior meets, a vehicle that is not
#: priceable) is as much a function of them and is held too, so that a quote priced in a
#: thread (`posteriors.OffTheLoop`) leaves its outcome, whichever it is, for the event loop to
#: answer with (without its traceback, whose frames would keep the request's objects alive).
_QUOTES: Memo[tuple[Any, ...], QuoteBody | ServiceError] = Memo("quote_bodies")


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
) -> QuoteBody:
    """The quote's figures from a profile (None: a new vehicle, priced at the prior), the
    request and what the tenant has active, as the body each answer of them completes with
    its own time (pure: nothing stored; memoised, refusals too)."""

    def outcome() -> QuoteBody | ServiceError:
        try:
            return _compute_quote(profile, request, context)
        except ServiceError as exc:
            return exc.with_traceback(None)

    found = _QUOTES.get(quote_key(profile, request, context), outcome)
    if isinstance(found, ServiceError):
        raise copy.copy(found)  # each request its own (and its own traceback)
    return found


def _compute_quote(
    profile: ProfileOut | None, request: QuoteRequest, context: PricingContext
) -> QuoteBody:
    basis = choose_basis(
        profile,
        request,
        tenant_id=context.tenant_id,
        prior=context.prior,
        family_name=context.model_family,
    )
    terms = quote_terms(request, context.calibration)
    frequency = basis.frequency(quoted=True)
    money = priced(frequency, basis.shares, request, terms)
    source, calibration = basis.source, context.calibration
    # Validated as the preview it is, then dumped: the body leaves its time out (each answer
    # has its own), so the one given here is only the time these figures were priced.
    preview = QuotePreview(
        vehicle_id=request.vehicle_id,
        profile_version=profile.version if profile is not None else None,
        model_version=MODEL_VERSION,
        created_at=utc_now(),
        currency=request.currency,
        exposure=request.exposure,
        traffic=request.traffic,
        severity=terms.severity,
        pricing=request.pricing.model_copy(
            update={"claims_per_crash": terms.claims_per_crash, "basis": source.basis}
        ),
        overrides=request.overrides,
        trips_per_year=money.trips_per_year,
        accidents_per_trip=money.accidents_per_trip,
        expected_claims_per_year=money.expected_claims_per_year,
        aggregate_loss_mean=money.loss_mean,
        aggregate_loss_sd=money.loss_sd,
        traffic_results=_traffic_results(basis, frequency, request),
        pure_premium=str(money.money.pure_premium),
        risk_loading=str(money.money.risk_loading),
        expense_loading=str(money.money.expense_loading),
        gross_premium=str(money.money.gross_premium),
        basis=source.basis,
        prior_id=source.prior.prior_id if source.prior is not None else None,
        calibration_id=calibration.calibration_id if calibration is not None else None,
        calibration_stale=calibration is not None and calibration.stale,
        model_family=context.model_family,
        credibility=source.credibility(basis, frequency),
        band=claims_band(frequency, basis.shares, terms, money, request.currency),
        row_parameters=frequency.point.row_parameters(),
        explanation=explanation(basis, frequency, request, terms, context.prior),
    )
    return QuoteBody.of(preview)


def _traffic_results(
    basis: FrequencyBasis, frequency: Frequency, request: QuoteRequest
) -> list[TrafficResult]:
    """The chain per traffic item (no traffic: one item at the profile's reference density)."""
    profile = basis.profile
    reference = (
        profile.p0_model.reference_density_veh_per_km
        if profile is not None and profile.p0_model is not None
        else None
    )
    items: list[TrafficItem | None] = [*request.traffic] if request.traffic else [None]
    return [
        TrafficResult(
            share=share,
            density_veh_per_km=item.density if item is not None else reference,
            p0=p0,
            h0=h,
            expected_trip_s=finite_or_none(trip_s),
        )
        for share, item, p0, h, trip_s in zip(
            basis.shares, items, frequency.point.p0, frequency.h, frequency.trip_s, strict=True
        )
    ]
