"""The per_state family's point in a quote (docs/model.md, section 14): each conflict row's
alpha_i and beta_i, and the chain they make per traffic item.

On the posterior each row is its conjugate update about the shared point with the prior's
strengths (without strengths, each row at its own MLE and a row its data do not identify at the
shared point); on the MLE no prior is used: each row at its own MLE, a row without the data for
it at the paper MLE's. The rows' own spread about their conditional means is left out of the
posterior's integral (a row with little data sits near the shared point, which is integrated;
one with much data has little spread). The family takes no override: its rows each have their
own alpha and beta, fitted under the profile's conflict state.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from app.errors import FieldIssue, InvalidInputError
from app.schemas.priors import PriorOut
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuoteRequest, RowParameters
from app.services.chain_figures import mle_p0
from app.services.memo import memoised
from app.services.posteriors import point_p0, vehicle_posterior
from app.services.priors import per_state_strength_of
from app.services.stored_profiles import profile_counts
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

    def chain(self, space: StateSpace, p0: float) -> tuple[float, float]:
        """h(0) and the expected trip length (s) of the rows' chain at this p0."""
        return per_state_figures(space, self.alpha, self.beta, p0, self.p3)

    def elasticities(self, space: StateSpace) -> tuple[tuple[float, ...], ...] | None:
        """None: the elasticities of h0 (`models.sensitivity`) are the paper chain's."""
        return None

    def row_parameters(self) -> RowParameters:
        return RowParameters(alpha=list(self.alpha), beta=list(self.beta), shrunk=self.shrunk)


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
        centre_gamma = profile.alpha + profile.beta
        centre_theta = profile.alpha / centre_gamma if centre_gamma > 0 else 0.0
        p3 = profile.p3
        p0 = mle_p0(profile, densities)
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
