"""Fleet priors (docs/model.md, section 10): fit one from the tenant's vehicles or set one by hand.

They are versioned records (`services.versioned_records`); a vehicle's posterior under one is
`services.posteriors`'.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import orjson
from sqlalchemy.orm import Session

from app.config import Settings
from app.db import priors as queries
from app.db import versioned
from app.db.base import utc_now
from app.db.tables import Prior
from app.errors import FieldIssue, InvalidInputError, NotFoundError
from app.schemas.common import Page
from app.schemas.priors import (
    BetaParameters,
    FleetDispersion,
    PartCapped,
    PartTripCorrelation,
    PartVehicles,
    PerStateFit,
    PerStateStrength,
    PriorBalance,
    PriorBetweenTrips,
    PriorOut,
    PriorRequest,
    PriorTripCorrelation,
)
from app.schemas.profiles import ProfileOut
from app.services.state_spaces import resolved, space_from_json, space_to_json
from app.services.stored_counts import counts_from_json, moments_from_json
from app.services.tenants import TenantRef, default_space
from app.services.versioned_records import VersionedRecords
from models import (
    DISPERSION_PARTS,
    PARTS,
    Balance,
    BetaPrior,
    FleetPrior,
    InvalidParameterError,
    PartCorrelation,
    PartMoments,
    StrengthFit,
    TransitionCounts,
    fit_fleet_prior,
    fit_per_state_strength,
    fleet_balance,
    fleet_correlation,
    fleet_dispersion,
    trip_trials,
)
from models import PerStateStrength as ModelPerStateStrength


def _out(row: Prior) -> PriorOut:
    return PriorOut.model_validate({**row.body, "active": row.active})


#: The tenant's priors; parsed by primary key once per process, `active` as when first read
#: (whether a prior is active is read from the database by each transaction that prices).
PRIORS = VersionedRecords(Prior, "prior", "pr_", _out)
#: What a prior id is: "pr_" and 32 lowercase hex digits.
PRIOR_ID_PATTERN = PRIORS.id_pattern


def fleet_prior_of(prior: PriorOut) -> FleetPrior:
    """The model's FleetPrior of a stored prior, with its between-trip correlations (none for
    priors made before they were fitted)."""
    parts: dict[str, BetaParameters] = {name: getattr(prior, name) for name in PARTS}
    return FleetPrior.of(
        {name: BetaPrior(part.a, part.b) for name, part in parts.items()}, _correlation_of(prior)
    )


def _correlation_of(prior: PriorOut) -> dict[str, PartCorrelation]:
    """Per part, the between-trip correlation the prior prices with (parts without: rho = 0)."""
    stored = prior.trip_correlation
    if stored is None:
        return {}
    found = {name: getattr(stored, name) for name in type(stored).model_fields}
    return {
        name: PartCorrelation(rho=part.rho, trials_per_trip=part.trials_per_trip)
        for name, part in found.items()
        if part is not None
    }


@dataclass(frozen=True)
class FleetFit:
    """A prior fitted to a fleet: each part's Beta, and what the fit used."""

    parts: dict[str, BetaParameters]
    n_vehicles: PartVehicles
    capped: PartCapped
    per_state: PerStateStrength | None
    per_state_fit: PerStateFit | None
    between_trips: PriorBetweenTrips | None
    trip_correlation: PriorTripCorrelation | None
    balance: PriorBalance | None


def fleet_for_request(
    session: Session, tenant: TenantRef, settings: Settings
) -> tuple[int, list[tuple[str, str, str | None]] | None]:
    """How many vehicles the tenant has, and, if a request fits them (at most
    `prior_sync_max_vehicles`), their state spaces, counts and trip moments as stored, for
    `fit_fleet`. None: a job fits them (`services.prior_jobs`)."""
    vehicles = queries.fleet_size(session, tenant.id)
    if vehicles > settings.prior_sync_max_vehicles:
        return vehicles, None
    return vehicles, queries.fleet_texts(session, tenant.id)


def fleet_space(tenant: TenantRef, settings: Settings) -> dict[str, Any]:
    """The stored form of the state space a fleet prior of the tenant is fitted under."""
    return space_to_json(default_space(tenant, settings))


def fit_fleet(
    rows: list[tuple[str, str, str | None]], space: dict[str, Any], min_vehicles: int
) -> FleetFit:
    """The prior of the vehicles under `space` (its stored form) among `rows`, their state
    spaces, counts and trip moments as stored (`db.priors.fleet_texts`). Pure, so that a
    request runs it in its worker's CPU process and a job in its batch worker's thread. A
    fleet with too few vehicles with data for a part is a 422 naming `source`."""
    state_space = space_from_json(space)
    under = [
        (counts, moments)
        for stored_space, counts, moments in rows
        if orjson.loads(stored_space) == space
    ]
    fleet = [counts_from_json(state_space, orjson.loads(counts)) for counts, _ in under]
    recorded = [
        None if text is None else moments_from_json(orjson.loads(text)) for _, text in under
    ]
    moments = [found for found in recorded if found is not None]
    correlation = fleet_correlation(moments)
    try:
        fitted = fit_fleet_prior(
            fleet,
            min_units=min_vehicles,
            correlation=correlation,
            recorded=[{} if found is None else trip_trials(found) for found in recorded],
        )
    except InvalidParameterError as exc:
        raise InvalidInputError(
            f"source: the fleet cannot give a prior for {exc.field}: {exc.reason} "
            f"(it has {exc.value} under the tenant's state space)",
            [FieldIssue("source", f"too few vehicles with data for {exc.field}")],
        ) from exc
    per_state, per_state_fit = _per_state_strength(fleet, min_units=min_vehicles)
    balance = fleet_balance(fitted.prior, state_space, fleet)
    return FleetFit(
        between_trips=_between_trips(moments),
        trip_correlation=_correlation_out(correlation),
        parts={
            name: BetaParameters(a=fitted.prior.part(name).a, b=fitted.prior.part(name).b)
            for name in PARTS
        },
        n_vehicles=PartVehicles(**{name: fitted.fits[name].n_units for name in PARTS}),
        capped=PartCapped(**{name: fitted.fits[name].capped for name in PARTS}),
        per_state=per_state,
        per_state_fit=per_state_fit,
        balance=None if balance is None else _balance_out(balance),
    )


def _between_trips(vehicles: list[tuple[PartMoments, ...]]) -> PriorBetweenTrips | None:
    """Each part's dispersion over the vehicles' trips (None: no vehicle has two trips)."""
    if not vehicles:
        return None

    def part(name: str) -> FleetDispersion | None:
        found = fleet_dispersion([moments[PARTS.index(name)] for moments in vehicles])
        return None if found is None else FleetDispersion.of(found, vehicles=found.vehicles)

    parts = {name: part(name) for name in DISPERSION_PARTS}
    if all(value is None for value in parts.values()):
        return None
    return PriorBetweenTrips(**parts)


def _correlation_out(correlation: dict[str, PartCorrelation]) -> PriorTripCorrelation | None:
    if not correlation:
        return None
    return PriorTripCorrelation(
        **{
            name: PartTripCorrelation(rho=part.rho, trials_per_trip=part.trials_per_trip)
            for name, part in correlation.items()
        }
    )


def _balance_out(balance: Balance) -> PriorBalance:
    fleet = balance.fleet
    ratio_low, ratio_high = balance.ratio_interval
    return PriorBalance(
        predictive_mean_h0=balance.predictive_mean,
        fleet_mean_h0=fleet.mean,
        fleet_mean_standard_error=fleet.standard_error,
        fleet_mean_low=fleet.low,
        fleet_mean_high=fleet.high,
        ratio=balance.ratio,
        ratio_low=ratio_low,
        ratio_high=ratio_high,
        vehicles=fleet.n_vehicles,
        min_trips=fleet.min_trips,
    )


def create_prior(
    session: Session,
    tenant: TenantRef,
    request: PriorRequest,
    settings: Settings,
    fitted: FleetFit | None,
) -> PriorOut:
    """Store a prior under the tenant's default state space, fitted (source "fleet":
    `fitted`, from `fit_fleet`) or taken (source "manual"), as the tenant's next version, and
    activate it if asked."""
    space = default_space(tenant, settings)
    prior_id, version = PRIORS.next_record(session, tenant.id, active=request.activate)
    n_vehicles: PartVehicles | None = None
    capped: PartCapped | None = None
    per_state_fit: PerStateFit | None = None
    balance: PriorBalance | None = None
    between_trips: PriorBetweenTrips | None = None
    trip_correlation: PriorTripCorrelation | None = None
    if fitted is not None:
        parts = fitted.parts
        n_vehicles, capped = fitted.n_vehicles, fitted.capped
        per_state, per_state_fit = fitted.per_state, fitted.per_state_fit
        balance, between_trips = fitted.balance, fitted.between_trips
        trip_correlation = fitted.trip_correlation
    else:
        parts = {  # all four: the schema says
            name: BetaParameters(a=getattr(request, name).a, b=getattr(request, name).b)
            for name in PARTS
        }
        per_state = request.per_state
    prior = PriorOut(
        prior_id=prior_id,
        version=version,
        active=request.activate,
        source=request.source,
        created_at=utc_now(),
        config=resolved(space),
        n_vehicles=n_vehicles,
        capped=capped,
        per_state=per_state,
        per_state_fit=per_state_fit,
        between_trips=between_trips,
        trip_correlation=trip_correlation,
        balance=balance,
        **parts,
    )
    PRIORS.add(
        session,
        Prior(
            prior_id=prior.prior_id,
            tenant_id=tenant.id,
            version=version,
            active=prior.active,
            created_at=prior.created_at,
            body=prior.model_dump(mode="json", exclude={"active"}),
        ),
    )
    return prior


def _per_state_strength(
    fleet: list[TransitionCounts], *, min_units: int
) -> tuple[PerStateStrength | None, PerStateFit | None]:
    """The per_state family's strengths fitted over the fleet, or none where it has too few
    (vehicle, row) units (the paper parts may still be fitted then)."""
    try:
        fitted = fit_per_state_strength(fleet, min_units=min_units)
    except InvalidParameterError:
        return None, None
    return (
        PerStateStrength(gamma=fitted.gamma.concentration, theta=fitted.theta.concentration),
        PerStateFit(
            gamma_units=fitted.gamma.n_units,
            theta_units=fitted.theta.n_units,
            gamma_capped=fitted.gamma.capped,
            theta_capped=fitted.theta.capped,
        ),
    )


def per_state_strength_of(prior: PriorOut) -> ModelPerStateStrength | None:
    """The model's strengths of a stored prior (None: it has none). Only the concentrations
    enter the shrinkage; the fit's record stays with the prior."""
    if prior.per_state is None:
        return None
    gamma, theta = prior.per_state.gamma, prior.per_state.theta
    return ModelPerStateStrength(
        gamma=StrengthFit(gamma, math.nan, 0, 0, False),
        theta=StrengthFit(theta, math.nan, 0, 0, False),
    )


def read_prior(session: Session, tenant: TenantRef, prior_id: str) -> PriorOut:
    """A stored prior."""
    return _out(PRIORS.found(session, tenant.id, prior_id))


def read_active_prior(session: Session, tenant: TenantRef) -> PriorOut:
    """The tenant's active prior; 404 when quotes use the MLE."""
    row = versioned.get_active(session, Prior, tenant.id)
    if row is None:
        raise NotFoundError("the tenant has no active prior: quotes use the MLE")
    return _out(row)


def list_priors(
    session: Session, tenant: TenantRef, *, limit: int, cursor: str | None
) -> Page[PriorOut]:
    """The tenant's priors, newest first."""
    rows, next_cursor = PRIORS.page(session, tenant.id, limit=limit, cursor=cursor)
    return Page[PriorOut](items=[_out(row) for row in rows], next_cursor=next_cursor)


def activate_prior(session: Session, tenant: TenantRef, prior_id: str) -> PriorOut:
    """Make the prior the tenant's active one (the one active before is no longer)."""
    return _out(PRIORS.activate(session, tenant.id, prior_id))


def deactivate_prior(session: Session, tenant: TenantRef) -> None:
    """No prior is active: quotes go back to the MLE."""
    PRIORS.deactivate(session, tenant.id)


def prior_by_pk(session: Session, prior_pk: int) -> PriorOut:
    """A prior read and parsed once per process (its `active` as it was when first read)."""
    return PRIORS.by_pk(session, prior_pk)


def serves(prior: PriorOut, profile: ProfileOut) -> bool:
    """A prior serves only the vehicles under the state space it was made under (docs/service.md,
    Priors, calibrations and the quote's basis)."""
    return prior.config == profile.config
