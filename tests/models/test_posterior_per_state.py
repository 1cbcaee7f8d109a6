"""The per_state family on a vehicle's posterior (models.posterior with `rows`): E[h0] over
the shared (gamma, theta, p3, p0) with each row a function of the shared point, against a
million draws through bands built here by hand, and the paper family where they must agree."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from models import (
    BetaPrior,
    InvalidParameterError,
    PerStateStrength,
    PricingPosterior,
    RiskChain,
    RowShrinkage,
    StateSpace,
    StrengthFit,
    TransitionCounts,
    VehiclePosterior,
    row_counts,
    simulate_trips,
)
from models.exit import exit_probabilities_from_zero

SPACE = StateSpace.from_config()
D, C = SPACE.n_intervals, SPACE.conflict_state
STRENGTH = PerStateStrength(
    gamma=StrengthFit(40.0, math.nan, 0, 0, False), theta=StrengthFit(15.0, math.nan, 0, 0, False)
)
#: A thin vehicle's shared posterior (a few trips under a fleet prior).
THIN = VehiclePosterior(
    gamma=BetaPrior(26.0, 74.0),
    theta=BetaPrior(18.0, 16.0),
    p3=BetaPrior(5.0, 330.0),
    p0=BetaPrior(340.0, 40.0),
    credibility={},
)


def thin_counts() -> TransitionCounts:
    chain = RiskChain.from_parameters(SPACE, alpha=0.2, beta=0.3, p0=0.85, p3=0.02)
    return simulate_trips(chain, 3, seed=4).counts()


def reference_draws(
    posterior: VehiclePosterior, counts: TransitionCounts, n: int, *, seed: int
) -> NDArray[np.float64]:
    """h0 per draw: the shared parts drawn by numpy, each row's conjugate update written out
    here, the bands built by hand and h0 by the gambler's-ruin closed form (nothing of
    models.posterior or models.families' row map is used)."""
    rng = np.random.default_rng(seed)
    g = rng.beta(posterior.gamma.a, posterior.gamma.b, n)[:, None]
    t = rng.beta(posterior.theta.a, posterior.theta.b, n)[:, None]
    p3 = rng.beta(posterior.p3.a, posterior.p3.b, n)
    p0 = rng.beta(posterior.p0.a, posterior.p0.b, n)
    m = counts.matrix
    k, total, errors, deviations = (np.zeros(D) for _ in range(4))
    for i in range(1, D + 1):
        down, stay, up = m[i, :i].sum(), m[i, i], m[i, i + 1 : D + 2].sum()
        a, b = (down, stay) if i < C else (up, stay) if i > C else (0, 0)
        k[i - 1] = a + b if i != C else down + up
        total[i - 1] = down + stay + up
        errors[i - 1], deviations[i - 1] = a, a + b
    s_g, s_t = STRENGTH.gamma.concentration, STRENGTH.theta.concentration
    gamma = (s_g * g + k) / (s_g + total)
    theta = (s_t * t + errors) / (s_t + deviations)
    theta[:, C - 1] = t[:, 0]
    alpha = gamma * theta
    up = np.empty((n, D + 1))
    down = np.empty((n, D + 1))
    up[:, 0], down[:, 0] = (1 - p3) * (1 - p0), p3
    for i in range(1, D + 1):
        a, keep = alpha[:, i - 1], 1 - gamma[:, i - 1]
        if i < C:
            up[:, i], down[:, i] = keep, a
        elif i == C:
            up[:, i] = down[:, i] = gamma[:, i - 1] / 2
        else:
            up[:, i], down[:, i] = a, keep
    h0: NDArray[np.float64] = exit_probabilities_from_zero(up, down)
    return h0


def test_e_h0_of_per_state_rows_is_a_million_draws_mean() -> None:
    counts = thin_counts()
    model = PricingPosterior(SPACE, THIN, [1.0], rows=RowShrinkage.of(counts, STRENGTH))
    got = model.frequency()
    draws = reference_draws(THIN, counts, 10**6, seed=8)
    # Four standard errors of the draws' mean plus the rule's stated error (below 1%).
    tolerance = 4 * draws.std() / math.sqrt(draws.size) + got.relative_error * got.mean
    assert got.relative_error < 0.01
    assert abs(got.mean - draws.mean()) <= tolerance
    band = model.band([1, 2, 3])
    assert band.q05 <= band.q50 <= band.q95
    assert band.q50 == pytest.approx(float(np.median(draws)), rel=0.1)  # 4000 draws' median


def test_without_data_every_row_is_the_shared_point_and_the_families_agree() -> None:
    empty = TransitionCounts.zeros(SPACE)
    paper = PricingPosterior(SPACE, THIN, [1.0])
    for strength in (STRENGTH, None):
        per_state = PricingPosterior(SPACE, THIN, [1.0], rows=RowShrinkage.of(empty, strength))
        assert per_state.frequency().mean == pytest.approx(paper.frequency().mean, rel=1e-12)
        assert per_state.band([5]).q50 == pytest.approx(paper.band([5]).q50, rel=1e-12)


def test_the_plug_in_at_the_means_is_far_below_e_h0() -> None:
    # Why the per_state quote integrates: h0 grows like alpha^(D - c), so at the posterior's
    # means it is several times smaller than its mean for a thin vehicle.
    counts = thin_counts()
    shrinkage = RowShrinkage.of(counts, STRENGTH)
    mean = PricingPosterior(SPACE, THIN, [1.0], rows=shrinkage).frequency().mean
    gamma, theta = shrinkage.rows_at(THIN.gamma.mean, THIN.theta.mean)
    plug_in = reference_draws(
        VehiclePosterior(
            gamma=BetaPrior(THIN.gamma.mean * 1e9, (1 - THIN.gamma.mean) * 1e9),
            theta=BetaPrior(THIN.theta.mean * 1e9, (1 - THIN.theta.mean) * 1e9),
            p3=BetaPrior(THIN.p3.mean * 1e9, (1 - THIN.p3.mean) * 1e9),
            p0=BetaPrior(THIN.p0.mean * 1e9, (1 - THIN.p0.mean) * 1e9),
            credibility={},
        ),
        counts,
        10,
        seed=1,
    )
    assert gamma.shape == theta.shape == (D,)
    assert mean > 2 * float(plug_in.mean())


def test_rows_take_no_shared_override_and_must_fit_the_space() -> None:
    rows = RowShrinkage.of(thin_counts(), STRENGTH)
    with pytest.raises(InvalidParameterError) as error:
        PricingPosterior(SPACE, THIN, [1.0], rows=rows, alpha=0.1)
    assert error.value.field == "alpha"
    other = StateSpace.from_config(n_intervals=4, conflict_state=2)
    with pytest.raises(InvalidParameterError) as error:
        PricingPosterior(other, THIN, [1.0], rows=rows)
    assert error.value.field == "rows"
    assert row_counts(thin_counts()).n_rows == D
