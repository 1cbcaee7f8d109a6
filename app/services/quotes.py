"""Quotes: a premium from a vehicle's latest profile, stored as issued (SPEC 7).

A quote keeps its inputs, the profile version and the model version; recomputing it from
those gives the same figures.
"""

from __future__ import annotations

import secrets
import threading
from functools import lru_cache

from cachetools import LRUCache
from sqlalchemy.orm import Session

from app.db import repositories
from app.db.base import utc_now
from app.errors import FieldIssue, NotFoundError, NotPriceableError
from app.schemas.common import Page, ResolvedStateSpace
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import MINOR_UNIT_DIGITS, QuoteOut, QuoteRequest, TrafficResult
from app.services.codec import fields_under, finite_or_none
from app.services.pagination import decode_cursor
from app.services.profiles import p0_model_from
from app.services.tenants import TenantRef
from models import (
    MODEL_VERSION,
    RiskChain,
    StateSpace,
    TrafficExposure,
    claim_frequency,
    compound_poisson_moments,
    exit_analysis,
    price,
)

# What is a pure function of its arguments is memoised with functools.lru_cache (bounded,
# least recently used first, thread-safe, in C): the state spaces and the exit figures. The
# profiles are read through a session, which is not part of their key, so they are kept in a
# cachetools LRUCache by hand (below).

#: A stored state space: frame period, Thrd_detect, Thrd_deadline, D and c.
_ConfigKey = tuple[float, float, float, int, int]


@lru_cache(maxsize=1024)
def _state_space(
    config: _ConfigKey, conflict_state: int | None, conflict_threshold_s: float | None
) -> StateSpace:
    """The profile's state space, or the same with another conflict state (memoised: building
    one checks its decimal edges, which costs more than the rest of a quote)."""
    frame_period_s, detect_s, deadline_s, n_intervals, stored_conflict_state = config
    if conflict_state is None and conflict_threshold_s is None:
        return StateSpace(
            frame_period_s=frame_period_s,
            detect_s=detect_s,
            deadline_s=deadline_s,
            n_intervals=n_intervals,
            conflict_state=stored_conflict_state,
        )
    return StateSpace.from_config(
        frame_period_s=frame_period_s,
        detect_s=detect_s,
        deadline_s=deadline_s,
        n_intervals=n_intervals,
        conflict_state=conflict_state,
        conflict_threshold_s=conflict_threshold_s,
    )


def _space_for(config: ResolvedStateSpace, request: QuoteRequest) -> StateSpace:
    key = (
        config.frame_period_s,
        config.detect_s,
        config.deadline_s,
        config.n_intervals,
        config.conflict_state,
    )
    overrides = request.overrides
    if overrides and (overrides.conflict_state or overrides.conflict_threshold_s):
        with fields_under("overrides"):
            return _state_space(key, overrides.conflict_state, overrides.conflict_threshold_s)
    return _state_space(key, None, None)


@lru_cache(maxsize=16_384)
def _exit_figures(
    space: StateSpace, alpha: float, beta: float, p0: float, p3: float
) -> tuple[float, float]:
    """h(0) and the expected trip length (s) of the chain with these parameters: a pure
    function, so memoised. It raises on parameters that make no chain (never cached)."""
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    analysis = exit_analysis(chain)
    return analysis.h0, analysis.expected_trip_s


#: What a quote id is: "q_" and 32 lowercase hex digits, as `compute_quote` issues them. A path
#: segment of another shape is a 422 naming it (an unknown one of this shape is a 404).
QUOTE_ID_PATTERN = r"^q_[0-9a-f]{32}$"


def compute_quote(profile: ProfileOut, request: QuoteRequest) -> QuoteOut:
    """The quote's figures from a profile and the request (pure: nothing stored)."""
    overrides = request.overrides
    alpha = overrides.alpha if overrides and overrides.alpha is not None else profile.alpha
    beta = overrides.beta if overrides and overrides.beta is not None else profile.beta
    # What the data do not determine is the fit's to say (`RiskFit.unidentifiable_parameters`,
    # stored with the profile); an override supplies alpha or beta.
    missing = [
        name
        for name in profile.unidentifiable_parameters
        if not (name == "alpha" and overrides and overrides.alpha is not None)
        and not (name == "beta" and overrides and overrides.beta is not None)
    ]
    if missing:
        raise NotPriceableError(
            f"profile {profile.version} of {profile.vehicle_id!r} does not determine "
            f"{', '.join(missing)}: post more data"
            + (" or give overrides.alpha and overrides.beta" if "alpha" in missing else ""),
            [
                FieldIssue(
                    f"overrides.{name}" if name in ("alpha", "beta") else "vehicle_id",
                    f"{name} is not identifiable from the vehicle's data",
                )
                for name in missing
            ],
        )
    # As the profile's list says:
    assert alpha is not None
    assert beta is not None
    assert profile.p3 is not None
    assert profile.p0_model is not None
    space = _space_for(profile.config, request)
    p0_model = p0_model_from(profile.p0_model)
    items = request.traffic or []
    densities: list[float | None] = [item.density for item in items] or [None]
    shares = [item.share for item in items] or [1.0]
    exposures, results = [], []
    for index, (share, density) in enumerate(zip(shares, densities, strict=True)):
        with fields_under(f"traffic[{index}]" if items else ""):
            p0 = p0_model.p0(density)
        with fields_under("overrides" if overrides else ""):
            h0, trip_s = _exit_figures(space, alpha, beta, p0, profile.p3)
        exposures.append(TrafficExposure(share, h0, trip_s))
        results.append(
            TrafficResult(
                share=share,
                density_veh_per_km=(
                    density
                    if density is not None
                    else finite_or_none(p0_model.reference_density_veh_per_km)
                ),
                p0=p0,
                h0=h0,
                expected_trip_s=finite_or_none(trip_s),
            )
        )
    with fields_under(""):
        frequency = claim_frequency(
            exposures,
            trips_per_year=request.exposure.trips_per_year,
            driving_hours_per_year=request.exposure.driving_hours_per_year,
            claims_per_crash=request.pricing.claims_per_crash,
        )
        moments = compound_poisson_moments(
            frequency.expected_claims_per_year,
            severity_mean=request.severity.mean,
            severity_cv=request.severity.cv,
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
    return QuoteOut(
        quote_id="q_" + secrets.token_hex(16),
        vehicle_id=request.vehicle_id,
        profile_version=profile.version,
        model_version=MODEL_VERSION,
        created_at=utc_now(),
        currency=request.currency,
        exposure=request.exposure,
        traffic=request.traffic,
        severity=request.severity,
        pricing=request.pricing,
        overrides=request.overrides,
        trips_per_year=frequency.trips_per_year,
        accidents_per_trip=frequency.accidents_per_trip,
        expected_claims_per_year=frequency.expected_claims_per_year,
        aggregate_loss_mean=moments.mean,
        aggregate_loss_sd=moments.standard_deviation,
        traffic_results=results,
        pure_premium=str(money.pure_premium),
        risk_loading=str(money.risk_loading),
        expense_loading=str(money.expense_loading),
        gross_premium=str(money.gross_premium),
    )


#: Parsed profiles by (database, vehicle, version): a profile never changes once written, so
#: an entry is never stale. At most 4096 are held; the least recently used goes first. The
#: order of use changes on every read, so reads take the lock too: quotes are priced on the
#: event loop's thread today, and the lock (never contended there, 0.2 us) keeps the cache
#: sound for any other thread that prices one.
_PROFILES: LRUCache[tuple[str, int, int], ProfileOut] = LRUCache(maxsize=4096)
_PROFILES_LOCK = threading.Lock()


def _profile(session: Session, vehicle_pk: int, version: int) -> ProfileOut | None:
    """The stored profile, read and parsed once per process (a missing one is not cached)."""
    key = (str(session.get_bind().engine.url), vehicle_pk, version)
    try:
        with _PROFILES_LOCK:
            return _PROFILES[key]
    except KeyError:
        pass
    row = repositories.get_profile(session, vehicle_pk, version)
    if row is None:
        return None
    profile = ProfileOut.model_validate(row.body)
    with _PROFILES_LOCK:
        _PROFILES[key] = profile
    return profile


_VEHICLES = "riskpricing.vehicle_versions"


def read_vehicles(session: Session, keys: list[tuple[int, str]]) -> None:
    """Read the (tenant id, vehicle id) vehicles that this transaction's quotes will price,
    with one query (a group commit's `prepare`); `create_quote` takes them from the session."""
    if keys:
        session.info[_VEHICLES] = repositories.get_vehicle_versions(session.connection(), keys)


def create_quote(session: Session, tenant: TenantRef, request: QuoteRequest) -> QuoteOut:
    """Price the vehicle's latest profile and queue the quote's INSERT; the transaction sends
    it with `repositories.insert_queued_quotes` before committing."""
    found = session.info.get(_VEHICLES, {}).get((tenant.id, request.vehicle_id))
    if found is None:  # not read ahead (or unknown: then this says so)
        found = repositories.get_vehicle_version(
            session.connection(), tenant.id, request.vehicle_id
        )
    if found is None:
        raise NotFoundError(
            f"vehicle {request.vehicle_id!r} not found",
            [FieldIssue("vehicle_id", "no such vehicle")],
        )
    vehicle_pk, version = found
    profile = _profile(session, vehicle_pk, version)
    if profile is None:
        raise NotFoundError(f"vehicle {request.vehicle_id!r} has no profile yet")
    quote = compute_quote(profile, request)
    repositories.queue_quote(
        session,
        quote_id=quote.quote_id,
        tenant_id=tenant.id,
        vehicle_pk=vehicle_pk,
        profile_version=quote.profile_version,
        model_version=quote.model_version,
        created_at=quote.created_at,
        body=quote.model_dump(mode="json"),
    )
    return quote


def read_quote(session: Session, tenant: TenantRef, quote_id: str) -> QuoteOut:
    """A stored quote, as issued."""
    row = repositories.get_quote(session, tenant.id, quote_id)
    if row is None:
        raise NotFoundError(f"quote {quote_id!r} not found")
    return QuoteOut.model_validate(row.body)


def list_quotes(
    session: Session, tenant: TenantRef, vehicle_id: str, *, limit: int, cursor: str | None
) -> Page[QuoteOut]:
    """A vehicle's quotes, newest first."""
    vehicle = repositories.get_vehicle(session, tenant.id, vehicle_id)
    if vehicle is None:
        raise NotFoundError(f"vehicle {vehicle_id!r} not found")
    rows = repositories.list_quotes(
        session, vehicle.id, before_id=decode_cursor(cursor), limit=limit + 1
    )
    items = [QuoteOut.model_validate(row.body) for row in rows[:limit]]
    next_cursor = str(rows[limit - 1].id) if len(rows) > limit else None
    return Page[QuoteOut](items=items, next_cursor=next_cursor)
