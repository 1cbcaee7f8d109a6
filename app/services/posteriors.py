"""A vehicle's posterior under the tenant's prior, as quotes, profiles and calibrations see it
(docs/model.md, section 10): each part's credibility, and the frequency of a traffic profile with
its band.

One rule for all three: E[h_j] and Var(sum_j s_j h_j) by `models.PricingPosterior`'s tensor
quadrature over gamma, theta, p3 and p0 (p0 from the profile's logistic at each density where
it has one, else from its Beta), the band from its seeded draws. A vehicle with no profile (a
new vehicle) has the prior as its posterior.

Results are memoised per (prior, vehicle, profile version, state space, densities, shares,
overrides): prior ids are unique and profiles never change, so an entry is never stale.

Their work is bounded (`models.MAX_RULE_POINTS`), but may still be a second: too much for the
event loop. A caller on the loop says how much of it figures may take there (`loop_share`);
figures that would take more raise `OffTheLoop` before their work, and the caller computes
them again in a thread (where no share is set), whose figures the memo then has.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

from app.schemas.priors import BetaParameters, PartPosterior, PriorOut, ProfileCredibility
from app.schemas.profiles import ProfileOut
from app.services.memo import Memo
from app.services.priors import fleet_prior_of, per_state_strength_of
from app.services.state_spaces import space_of
from app.services.stored_profiles import p0_model_from, profile_counts
from models import (
    BAND_DRAWS,
    NO_TRIPS,
    PARTS,
    TARGET_RELATIVE_ERROR,
    BetaPrior,
    Family,
    LogisticP0,
    PartCounts,
    PosteriorBand,
    PosteriorFrequency,
    PricingPosterior,
    QuadratureNodes,
    RowShrinkage,
    StateSpace,
    TransitionCounts,
    TripTrials,
    VehiclePosterior,
)


class OffTheLoop(Exception):  # noqa: N818 - a signal to its caller, not an error
    """Posterior figures would take more of the event loop than its caller's `loop_share`
    left: compute them in a thread."""


#: What is left of the current loop share, in rule points (None: no share, as in a thread).
_SHARE: ContextVar[list[int] | None] = ContextVar("riskpricing_loop_share", default=None)


@contextlib.contextmanager
def loop_share(points: int) -> Iterator[None]:
    """Inside, the posterior figures computed (not found in the memo) on this thread may take
    `points` of work in all: their rules' points (`PricingPosterior.rule_points`) and their
    bands' draws per item. Figures that would go over, or whose rule would have to be
    refined, raise `OffTheLoop` before they are computed."""
    token = _SHARE.set([points])
    try:
        yield
    finally:
        _SHARE.reset(token)


def _spend(points: int) -> None:
    share = _SHARE.get()
    if share is not None:
        share[0] -= points
        if share[0] < 0:
            raise OffTheLoop


def vehicle_posterior(profile: ProfileOut | None, prior: PriorOut) -> VehiclePosterior:
    """Each part's conjugate posterior and Z (no profile: the prior, Z = 0)."""
    counts = (
        TransitionCounts.zeros(space_of(prior.config))
        if profile is None
        else profile_counts(profile)
    )
    return fleet_prior_of(prior).posterior(counts, recorded_trials(profile))


def recorded_trials(profile: ProfileOut | None) -> dict[str, TripTrials]:
    """Per part, the trials of the profile's recorded trips (none: no trips, or a profile
    fitted before they were stored, whose trials are then taken to come in trips of the
    fleet's size)."""
    if profile is None or profile.trip_trials is None:
        return {}
    return {
        name: TripTrials(part.trials, part.squares)
        for name in PARTS
        if (part := getattr(profile.trip_trials, name)) is not None
    }


def logistic_p0(profile: ProfileOut | None) -> LogisticP0 | None:
    """The profile's p0 density model as a normal about its MLE; None where p0 has no density
    model (then its Beta is used). Profiles fitted before the intercept-slope covariance was
    stored read it as 0."""
    if profile is None or profile.p0_model is None or not profile.p0_model.slope_identifiable:
        return None
    return LogisticP0.of(p0_model_from(profile.p0_model))


def point_p0(
    profile: ProfileOut | None, posterior: VehiclePosterior, densities: Sequence[float | None]
) -> tuple[float, ...]:
    """p0 per traffic item at the posterior's point: the profile's logistic MLE at each
    density (None: its reference density) where p0 has a density model, else p0's posterior
    mean (`logistic_p0` says which)."""
    if logistic_p0(profile) is None:
        return (posterior.p0.mean,) * len(densities)
    assert profile is not None
    assert profile.p0_model is not None
    model = p0_model_from(profile.p0_model)
    return tuple(model.p0(density) for density in densities)


@dataclass(frozen=True, slots=True)
class Figures:
    """A posterior's frequency over a traffic profile, its band, and its point estimate."""

    frequency: PosteriorFrequency
    band: PosteriorBand | None
    alpha: float
    """The point's alpha: the override, or the posterior mean E[gamma] E[theta] (scaled)."""
    beta: float
    """The point's beta: the override, or E[gamma] (1 - E[theta])."""
    p3: float
    """The posterior mean of p3."""
    p0: tuple[float, ...]
    """Per item, p0 at the point: the logistic's MLE at the density, or the Beta's mean."""


_FIGURES: Memo[tuple[Any, ...], Figures] = Memo("posterior_figures")


def posterior_figures(
    profile: ProfileOut | None,
    prior: PriorOut,
    space: StateSpace,
    densities: Sequence[float | None],
    shares: Sequence[float],
    *,
    alpha: float | None = None,
    beta: float | None = None,
    alpha_scale: float = 1.0,
    seed: Sequence[int] | None = None,
    family: Family = "paper",
) -> Figures:
    """E[h_j], Var and (with a seed) the band of the vehicle's posterior over the traffic
    profile, with alpha or beta fixed where given, or alpha scaled (memoised). A density of
    None is the profile's reference density. For the per_state family each row is its
    conjugate update about the shared point (`models.RowShrinkage`, with the prior's
    strengths), integrated with it."""
    vehicle = None if profile is None else (profile.vehicle_id, profile.version)
    key = (
        prior.prior_id,
        family,
        vehicle,
        space,
        tuple(densities),
        tuple(shares),
        alpha,
        beta,
        alpha_scale,
        None if seed is None else tuple(seed),
    )
    return _FIGURES.get(
        key,
        lambda: _figures(
            profile,
            prior,
            space,
            densities,
            shares,
            alpha=alpha,
            beta=beta,
            alpha_scale=alpha_scale,
            seed=seed,
            family=family,
        ),
    )


def _figures(
    profile: ProfileOut | None,
    prior: PriorOut,
    space: StateSpace,
    densities: Sequence[float | None],
    shares: Sequence[float],
    *,
    alpha: float | None,
    beta: float | None,
    alpha_scale: float,
    seed: Sequence[int] | None,
    family: Family,
) -> Figures:
    posterior = vehicle_posterior(profile, prior)
    rows = None
    if family == "per_state":
        counts = TransitionCounts.zeros(space) if profile is None else profile_counts(profile)
        rows = RowShrinkage.of(counts, per_state_strength_of(prior))
    logistic = logistic_p0(profile)
    model = (
        p0_model_from(profile.p0_model)
        if logistic is not None and profile is not None and profile.p0_model is not None
        else None
    )
    at = (
        [
            density if density is not None else model.reference_density_veh_per_km
            for density in densities
        ]
        if model is not None
        else None
    )
    fixed = alpha is not None or beta is not None  # for every trip
    pricing = PricingPosterior(
        space=space,
        posterior=posterior,
        shares=list(shares),
        densities_veh_per_km=at,
        p0_model=logistic,
        alpha=alpha,
        beta=beta,
        alpha_scale=alpha_scale,
        rows=rows,
        trips=None if rows is not None or fixed else fleet_prior_of(prior).trip_effect(),
    )
    if _SHARE.get() is None:
        frequency = pricing.frequency()
    else:  # the same figures, when they need no refinement
        _spend(pricing.rule_points(QuadratureNodes()))
        frequency = pricing.frequency(max_refinements=0)
        if frequency.relative_error > TARGET_RELATIVE_ERROR:
            raise OffTheLoop
    band = None
    if seed is not None:
        trip_points = 1 if pricing.trips is None else pricing.trips.nodes
        _spend(BAND_DRAWS * (1 if logistic is None else len(shares)) * trip_points)
        band = pricing.band(list(seed))
    p0 = point_p0(profile, posterior, densities)
    gamma, theta = posterior.gamma.mean, posterior.theta.mean
    return Figures(
        frequency=frequency,
        band=band,
        alpha=alpha_scale * gamma * theta if alpha is None else alpha,
        beta=gamma * (1 - theta) if beta is None else beta,
        p3=posterior.p3.mean,
        p0=p0,
    )


def _part(
    name: str,
    prior: BetaPrior,
    data: PartCounts,
    vehicle: VehiclePosterior,
    recorded: TripTrials,
) -> PartPosterior:
    successes, trials = data.part(name)
    posterior: BetaPrior = getattr(vehicle, name)
    return PartPosterior(
        successes=successes,
        trials=trials,
        estimate=successes / trials if trials else None,
        prior_mean=prior.mean,
        effective_trials=vehicle.effective_trials[name],
        trials_without_trips=recorded.without_trips(trials),
        posterior=BetaParameters(a=posterior.a, b=posterior.b),
        posterior_mean=posterior.mean,
        z=vehicle.credibility[name],
    )


_CREDIBILITY: Memo[tuple[str, tuple[str, int] | None], ProfileCredibility] = Memo(
    "profile_credibility"
)


def profile_credibility(profile: ProfileOut | None, prior: PriorOut) -> ProfileCredibility:
    """Each part's estimate, prior, posterior and Z, and h0 at the MLE, under the prior alone
    and under the posterior, at the profile's reference density (no profile: a vehicle with
    no data). Memoised, as `posterior_figures` is."""
    key = (prior.prior_id, None if profile is None else (profile.vehicle_id, profile.version))
    return _CREDIBILITY.get(key, lambda: _credibility(profile, prior))


def _credibility(profile: ProfileOut | None, prior: PriorOut) -> ProfileCredibility:
    fleet = fleet_prior_of(prior)
    space = space_of(prior.config if profile is None else profile.config)
    counts = TransitionCounts.zeros(space) if profile is None else profile_counts(profile)
    data = PartCounts.of(counts)
    recorded = recorded_trials(profile)
    vehicle = fleet.posterior(counts, recorded)
    parts = {
        name: _part(name, fleet.part(name), data, vehicle, recorded.get(name, NO_TRIPS))
        for name in PARTS
    }
    at_prior = posterior_figures(None, prior, space, [None], [1.0]).frequency
    posterior = posterior_figures(profile, prior, space, [None], [1.0]).frequency
    return ProfileCredibility(
        prior_id=prior.prior_id,
        prior_version=prior.version,
        **parts,
        h0_mle=profile.h0 if profile is not None else None,
        h0_prior=at_prior.mean,
        h0_posterior_mean=posterior.mean,
        h0_numerical_error=max(posterior.relative_error, at_prior.relative_error),
    )
