"""The per_state family's point of a quote (SPEC 11): each conflict row's alpha_i, beta_i and
the chain they make, per traffic item.

The rows are shrunk toward the vehicle's shared estimate, the centre: on the `mle` basis the
paper fit's MLE (gamma, theta), p0 and p3; on `posterior_mean` the posterior means of gamma,
theta, p3 and p0 under the active prior. The strengths are the prior's (`PriorOut.per_state`);
without them (no prior, or one that has none) each row is priced at its own MLE, and a row
its data do not identify at the centre. The quote is priced at that point (a plug-in: the
per_state family has no posterior integral, hence no band and no parameter uncertainty in the
loadings), and says which rows it used (`QuotePreview.row_parameters`).

An override of alpha or beta sets that parameter in every row; another conflict state is not
an override this family takes (its rows were fitted under the profile's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

from app.errors import FieldIssue, InvalidInputError
from app.schemas.priors import PriorOut
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuoteRequest
from app.services.codec import fields_under, p0_model_from, profile_counts, space_of
from app.services.posteriors import vehicle_posterior
from app.services.priors import per_state_strength_of, serves
from models import (
    StateSpace,
    TransitionCounts,
    per_state_exit,
    row0_probabilities,
    shrink_per_state,
)


@dataclass(frozen=True, slots=True)
class PerStatePoint:
    """The rows and row 0 a per_state quote is priced at."""

    alpha: tuple[float, ...]
    """alpha_i, rows 1..D."""
    beta: tuple[float, ...]
    """beta_i, rows 1..D."""
    p3: float
    p0: tuple[float, ...]
    """p0 per traffic item."""
    shrunk: bool
    """Whether the rows were shrunk (the prior had strengths) or are their own MLEs."""


def refuse_conflict_override(request: QuoteRequest) -> None:
    """The per_state rows are fitted under the profile's conflict state: another is a 422."""
    overrides = request.overrides
    if overrides and (overrides.conflict_state or overrides.conflict_threshold_s):
        field = "conflict_state" if overrides.conflict_state else "conflict_threshold_s"
        raise InvalidInputError(
            f"overrides.{field}: the per_state family's rows were fitted under the profile's "
            "conflict state; another is not an override it takes",
            [FieldIssue(f"overrides.{field}", "not available for the per_state family")],
        )


def per_state_point(
    profile: ProfileOut | None,
    prior: PriorOut | None,
    space: StateSpace,
    densities: Sequence[float | None],
    *,
    alpha: float | None = None,
    beta: float | None = None,
    alpha_scale: float = 1.0,
) -> PerStatePoint:
    """The point of the basis: the posterior's means where `prior` is given, else the
    profile's MLE. `alpha` or `beta` set
    that parameter in every row; `alpha_scale` scales every row's alpha."""
    if prior is not None:
        posterior = vehicle_posterior(profile, prior)
        centre_gamma, centre_theta = posterior.gamma.mean, posterior.theta.mean
        p3 = posterior.p3.mean
        model = p0_model_from(profile.p0_model) if profile and profile.p0_model else None
        slope = model is not None and model.slope_identifiable
        p0 = tuple(
            model.p0(density) if model is not None and slope else posterior.p0.mean
            for density in densities
        )
        strength = per_state_strength_of(prior)
    else:
        # `quote_pricing` has checked that the MLE is identified, or overridden.
        assert profile is not None
        assert profile.p3 is not None
        assert profile.p0_model is not None
        shared_alpha = profile.alpha if alpha is None else alpha
        shared_beta = profile.beta if beta is None else beta
        assert shared_alpha is not None
        assert shared_beta is not None
        centre_gamma = shared_alpha + shared_beta
        centre_theta = shared_alpha / centre_gamma if centre_gamma > 0 else 0.0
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
    alphas = rows.alpha * alpha_scale if alpha is None else [alpha] * space.n_intervals
    betas = rows.beta if beta is None else [beta] * space.n_intervals
    return PerStatePoint(
        alpha=tuple(float(value) for value in alphas),
        beta=tuple(float(value) for value in betas),
        p3=p3,
        p0=p0,
        shrunk=strength is not None,
    )


@lru_cache(maxsize=16_384)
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
    length there (s), as `posteriors.reference_frequency` gives the paper family's: on the
    posterior where the prior serves the vehicle, else on the MLE (None where the data do not
    determine it)."""
    space = space_of(profile.config)
    serving = prior if prior is not None and serves(prior, profile) else None
    if serving is None and profile.unidentifiable_parameters:
        return None, math.inf
    point = per_state_point(profile, serving, space, [None])
    return per_state_figures(space, point.alpha, point.beta, point.p0[0], point.p3)
