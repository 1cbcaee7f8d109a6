"""Risk profiles: fit a vehicle's counts and record every refit as a new version."""

from __future__ import annotations

from operator import attrgetter

from sqlalchemy.orm import Session

from app.db import repositories, versioned
from app.db import trip_history as trip_sums
from app.db.base import utc_now
from app.db.tables import Prior, RiskProfile, Vehicle
from app.errors import NotFoundError
from app.schemas.common import Page, finite_or_none
from app.schemas.profiles import (
    Interval,
    P0ModelOut,
    PartTripTrials,
    ProfileOut,
    ProfileTripTrials,
)
from app.services import priors
from app.services.listing_columns import profile_columns
from app.services.model_fit import fit_blocks, with_fit_blocks
from app.services.pagination import read_page
from app.services.posteriors import profile_credibility
from app.services.state_spaces import resolved, space_from_json
from app.services.stored_counts import counts_from_json, moments_from_json
from models import (
    MODEL_VERSION,
    PARTS,
    InvalidParameterError,
    P0Model,
    ParameterEstimate,
    PartMoments,
    TransitionCounts,
    empirical_risk_entropy,
    exit_analysis,
    fit_risk_model,
    model_risk_entropy,
)


def _interval(estimate: ParameterEstimate) -> Interval | None:
    if not estimate.identifiable:
        return None
    return Interval(low=estimate.ci95_low, high=estimate.ci95_high)


def _p0_out(model: P0Model) -> P0ModelOut:
    return P0ModelOut(
        intercept=finite_or_none(model.intercept),
        slope_per_veh_per_km=model.slope_per_veh_per_km,
        intercept_se=finite_or_none(model.intercept_se),
        slope_se=finite_or_none(model.slope_se),
        intercept_slope_cov=finite_or_none(model.intercept_slope_cov),
        slope_identifiable=model.slope_identifiable,
        reference_density_veh_per_km=finite_or_none(model.reference_density_veh_per_km),
        p0_at_reference=model.p0(),
        n_observations=model.n_observations,
    )


def _trip_trials(moments: tuple[PartMoments, ...] | None) -> ProfileTripTrials | None:
    if moments is None:
        return None
    return ProfileTripTrials(
        **{
            name: PartTripTrials(trials=part.sum_n, squares=part.sum_n2)
            for name, part in zip(PARTS, moments, strict=True)
        }
    )


def build_profile(
    vehicle: Vehicle,
    counts: TransitionCounts,
    *,
    version: int,
    moments: tuple[PartMoments, ...] | None = None,
) -> ProfileOut:
    """Fit `counts` and describe the result (the profile fields of `app.schemas.profiles`),
    with the between-trip `moments` of the vehicle's recorded trips (None: none)."""
    fit = fit_risk_model(counts)
    space = counts.space
    h0 = g0_s = trip_s = entropy_s = shannon = None
    reachable = None
    if fit.identifiable:
        analysis = exit_analysis(fit.chain())
        h0 = analysis.h0
        reachable = bool(analysis.accident_reachable[0])
        g0_s = finite_or_none(analysis.g0_s)
        trip_s = finite_or_none(analysis.expected_trip_s)
        try:
            entropy = model_risk_entropy(space, analysis)
            entropy_s, shannon = entropy.risk_entropy_s, entropy.shannon_entropy_bits
        except InvalidParameterError:
            pass  # trips may never end: no occupancy distribution
    fit_block, families = fit_blocks(counts, fit.alpha_beta)
    empirical_s = empirical_bits = None
    if counts.n_transitions > 0:
        empirical = empirical_risk_entropy(counts)
        empirical_s, empirical_bits = empirical.risk_entropy_s, empirical.shannon_entropy_bits
    return ProfileOut(
        vehicle_id=vehicle.vehicle_id,
        version=version,
        fitted_at=utc_now(),
        model_version=MODEL_VERSION,
        config=resolved(space),
        transition_counts=counts.matrix.tolist(),
        n_frames=counts.n_frames,
        n_trips=counts.n_trips,
        n_crashes=counts.n_crashes,
        identifiable=fit.identifiable,
        unidentifiable_parameters=fit.unidentifiable_parameters(),
        alpha=finite_or_none(fit.alpha.value),
        beta=finite_or_none(fit.beta.value),
        alpha_se=finite_or_none(fit.alpha.standard_error),
        beta_se=finite_or_none(fit.beta.standard_error),
        alpha_ci95=_interval(fit.alpha),
        beta_ci95=_interval(fit.beta),
        non_adjacent_share=finite_or_none(fit.non_adjacent_share),
        p0_model=_p0_out(fit.p0_model) if fit.p0_model is not None else None,
        p3=finite_or_none(fit.p3.value),
        h0=h0,
        accident_reachable=reachable,
        g0_s=g0_s,
        expected_trip_s=trip_s,
        risk_entropy_s=entropy_s,
        shannon_entropy_bits=shannon,
        empirical_risk_entropy_s=empirical_s,
        empirical_shannon_entropy_bits=empirical_bits,
        fit=fit_block,
        families=families,
        trip_trials=_trip_trials(moments),
    )


def refit(session: Session, vehicle: Vehicle) -> ProfileOut:
    """Fit the vehicle's current counts and store the result as its next profile version (with
    its recorded trips' sizes, as the transaction has them)."""
    counts = counts_from_json(space_from_json(vehicle.state_space), vehicle.counts)
    sums = trip_sums.get_sums(session, vehicle.id)
    vehicle.profile_version += 1
    profile = build_profile(
        vehicle,
        counts,
        version=vehicle.profile_version,
        moments=None if sums is None else moments_from_json(sums.moments),
    )
    session.add(
        RiskProfile(
            vehicle_pk=vehicle.id,
            version=profile.version,
            fitted_at=profile.fitted_at,
            model_version=profile.model_version,
            body=profile.model_dump(mode="json"),
        )
    )
    for name, value in profile_columns(profile).items():
        setattr(vehicle, name, value)
    return profile


def latest_stored_profile(
    session: Session, tenant_id: int, vehicle_id: str
) -> tuple[int, ProfileOut]:
    """The vehicle's primary key and its newest profile as stored (404s where either is
    missing)."""
    vehicle = repositories.get_vehicle(session, tenant_id, vehicle_id)
    if vehicle is None:
        raise NotFoundError(f"vehicle {vehicle_id!r} not found")
    row = repositories.get_profile(session, vehicle.id, vehicle.profile_version)
    if row is None:
        raise NotFoundError(f"vehicle {vehicle_id!r} has no profile yet")
    return vehicle.id, ProfileOut.model_validate(row.body)


def read_latest_profile(session: Session, tenant_id: int, vehicle_id: str) -> ProfileOut:
    """The vehicle's newest profile, as read."""
    _, profile = latest_stored_profile(session, tenant_id, vehicle_id)
    return _as_read(session, tenant_id, [profile])[0]


def list_profiles(
    session: Session, tenant_id: int, vehicle_id: str, *, limit: int, cursor: str | None
) -> Page[ProfileOut]:
    """Profile history, newest first; the cursor is the last version seen."""
    vehicle = repositories.get_vehicle(session, tenant_id, vehicle_id)
    if vehicle is None:
        raise NotFoundError(f"vehicle {vehicle_id!r} not found")
    rows, next_cursor = read_page(
        lambda before, n: repositories.list_profiles(
            session, vehicle.id, before_version=before, limit=n
        ),
        attrgetter("version"),
        limit=limit,
        cursor=cursor,
    )
    items = [ProfileOut.model_validate(row.body) for row in rows]
    return Page[ProfileOut](items=_as_read(session, tenant_id, items), next_cursor=next_cursor)


def _as_read(session: Session, tenant_id: int, profiles: list[ProfileOut]) -> list[ProfileOut]:
    """The profiles as read: each with its fit blocks (`model_fit.with_fit_blocks`) and,
    under the tenant's active prior (docs/model.md, section 10), its credibility block where the
    prior serves its state space."""
    profiles = [with_fit_blocks(profile) for profile in profiles]
    row = versioned.get_active(session, Prior, tenant_id)
    if row is None:
        return profiles
    prior = priors.prior_by_pk(session, row.id)
    return [
        profile.model_copy(update={"credibility": profile_credibility(profile, prior)})
        if priors.serves(prior, profile)
        else profile
        for profile in profiles
    ]
