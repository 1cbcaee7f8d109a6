"""The per_state family's rows in a quote (docs/model.md, section 14): each conflict row's alpha_i,
beta_i and the chain they make, per traffic item.

On `posterior_mean` the frequency is E[h0] over the vehicle's shared posterior (gamma, theta,
p3, p0 under the active prior), each row its conjugate update about the shared point with the
prior's strengths (`posteriors.posterior_figures` with the family; without strengths, each row
at its own MLE and a row its data do not identify at the shared point): the same integral,
band and mixed-Poisson loadings as the paper family's. The rows' own spread about their
conditional means is left out (a row with little data sits near the shared point, which is
integrated; one with much data has little spread). On `mle` no prior is used: each row at its
own MLE, a row without the data for it at the paper MLE's, and h0 at that point.

Here: the point either basis states (`row_parameters`: the rows at the posterior means, or
at the MLE) and its h0 and trip length. The family takes no override: its rows each have their
own alpha and beta, and were fitted under the profile's conflict state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from app.errors import FieldIssue, InvalidInputError
from app.schemas.priors import PriorOut
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuoteRequest
from app.services.field_errors import fields_under
from app.services.memo import memoised
from app.services.posteriors import point_p0, posterior_figures, vehicle_posterior
from app.services.priors import per_state_strength_of, serves
from app.services.stored_profiles import p0_model_from, profile_counts
from models import (
    StateSpace,
    TransitionCounts,
    per_state_exit,
    row0_probabilities,
    shrink_per_state,
)


@dataclass(frozen=True, slots=True)
class PerStatePoint:
    """The rows and row 0 of a per_state quote's point."""

    alpha: tuple[float, ...]
    """alpha_i, rows 1..D."""
    beta: tuple[float, ...]
    """beta_i, rows 1..D."""
    p3: float
    p0: tuple[float, ...]
    """p0 per traffic item."""
    shrunk: bool
    """Whether the rows were shrunk (the prior had strengths) or are their own MLEs."""


def refuse_overrides(request: QuoteRequest) -> None:
    """The per_state family takes no override: a 422 naming the one given."""
    overrides = request.overrides
    if overrides is None:
        return
    given = [
        name
        for name in ("alpha", "beta", "conflict_state", "conflict_threshold_s")
        if getattr(overrides, name) is not None
    ]
    if given:
        field = f"overrides.{given[0]}"
        raise InvalidInputError(
            f"{field}: the per_state family takes no override: its rows each have their own "
            "alpha and beta, fitted under the profile's conflict state",
            [FieldIssue(field, "not available for the per_state family")],
        )


def per_state_point(
    profile: ProfileOut | None,
    prior: PriorOut | None,
    space: StateSpace,
    densities: Sequence[float | None],
    *,
    alpha_scale: float = 1.0,
) -> PerStatePoint:
    """The rows at the posterior's means where `prior` is given, else at the profile's MLE
    (which the caller has checked is identified); every row's alpha times `alpha_scale`."""
    if prior is not None:
        posterior = vehicle_posterior(profile, prior)
        centre_gamma, centre_theta = posterior.gamma.mean, posterior.theta.mean
        p3 = posterior.p3.mean
        p0 = point_p0(profile, posterior, densities)
        strength = per_state_strength_of(prior)
    else:
        assert profile is not None
        assert profile.alpha is not None
        assert profile.beta is not None
        assert profile.p3 is not None
        assert profile.p0_model is not None
        centre_gamma = profile.alpha + profile.beta
        centre_theta = profile.alpha / centre_gamma if centre_gamma > 0 else 0.0
        p3 = profile.p3
        model = p0_model_from(profile.p0_model)
        p0s = []
        for index, density in enumerate(densities):
            with fields_under(f"traffic[{index}]" if density is not None else ""):
                p0s.append(model.p0(density))
        p0 = tuple(p0s)
        strength = None
    counts = TransitionCounts.zeros(space) if profile is None else profile_counts(profile)
    rows = shrink_per_state(
        counts, centre_gamma=centre_gamma, centre_theta=centre_theta, strength=strength
    )
    return PerStatePoint(
        alpha=tuple(float(value) for value in rows.alpha * alpha_scale),
        beta=tuple(float(value) for value in rows.beta),
        p3=p3,
        p0=p0,
        shrunk=strength is not None,
    )


@memoised
def per_state_figures(
    space: StateSpace, alpha: tuple[float, ...], beta: tuple[float, ...], p0: float, p3: float
) -> tuple[float, float]:
    """h(0) and the expected trip length (s) of the per_state chain with these rows (memoised
    as `chain_figures.exit_figures` is; rows that make no chain raise, never cached)."""
    p1, p2 = row0_probabilities(p0, p3)
    analysis = per_state_exit(space, alpha, beta, p1, p2, p3)
    return analysis.h0, analysis.expected_trip_s


def reference_frequency(profile: ProfileOut, prior: PriorOut | None) -> tuple[float | None, float]:
    """The per_state h0 quotes use at the profile's reference density and the expected trip
    length there (s), as `posteriors.reference_frequency` gives the paper family's: E[h0] on
    the posterior where the prior serves the vehicle, else h0 at the MLE (None where the data
    do not determine it)."""
    space = profile_counts(profile).space
    serving = prior if prior is not None and serves(prior, profile) else None
    if serving is None and profile.unidentifiable_parameters:
        return None, float("inf")
    point = per_state_point(profile, serving, space, [None])
    h0, trip_s = per_state_figures(space, point.alpha, point.beta, point.p0[0], point.p3)
    if serving is None:
        return h0, trip_s
    figures = posterior_figures(profile, serving, space, [None], [1.0], family="per_state")
    return float(figures.frequency.mean), trip_s
