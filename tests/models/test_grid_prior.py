"""The grid prior over (alpha, beta) (docs/model.md, section 10): the NPMLE's optimality gap,
E[h0] against a sum over the posterior by hand, the grid error against a finer grid, the
moment-matched Betas, a homogeneous fleet, and the comparison's checks on one seed."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy import special, stats

from benchmarks.compare_fleet_priors import compare, mle_h0
from models import RiskChain, StateSpace, exit_analysis, log_spline, simulate_trips
from models.check_fleets import CheckFleet, check_fleet
from models.credibility import PartCounts
from models.grid_posterior import P0_NODES, P3_NODES, vehicle_h0
from models.grid_prior import GridPrior, ParameterGrid, factored_units, fit_grid_prior
from models.quadrature import logit_beta_jacobi

SPACE = StateSpace.from_config()


@functools.cache
def small_fleet() -> CheckFleet:
    return check_fleet("uniform", 7, thin=60, thick=20)


@functools.cache
def small_prior(kind: str) -> GridPrior:
    data = [PartCounts.of(counts) for counts in small_fleet().counts]
    return fit_grid_prior(SPACE, data, kind="smooth" if kind == "smooth" else "npmle")


def test_npmle_meets_its_optimality_gap() -> None:
    # The Kiefer-Wolfowitz condition recomputed here from the likelihoods: the mean over
    # vehicles of L_ij / (L w)_i is at most 1 + 1e-6 at every grid point j.
    prior = small_prior("npmle")
    data = [PartCounts.of(counts) for counts in small_fleet().counts]
    log_lik = prior.grid.log_likelihoods(data).reshape(len(data), -1)
    lik = np.exp(log_lik - log_lik.max(axis=1, keepdims=True))
    marginal = lik @ prior.weights.ravel()
    assert np.max(np.mean(lik / marginal[:, None], axis=0)) <= 1.0 + 1e-6
    assert prior.weights.min() >= 0.0
    assert prior.weights.sum() == pytest.approx(1.0, abs=1e-12)


def test_mean_is_a_sum_over_the_posterior() -> None:
    # By hand: posterior w_j x binomial pmfs at each atom; h0 by the O(D) solver at each atom
    # and each Gauss node of p3 and p0. Rounding only: 1e-10 relative.
    prior = small_prior("npmle")
    d = PartCounts.of(small_fleet().counts[3])
    gamma, theta = prior.grid.gamma.ravel(), prior.grid.theta.ravel()
    weights = prior.weights.ravel()
    atoms = np.flatnonzero(weights > 0.0)
    post = (
        weights[atoms]
        * stats.binom.pmf(d.gamma[0], d.gamma[1], gamma[atoms])
        * stats.binom.pmf(d.theta[0], d.theta[1], theta[atoms])
    )
    post /= post.sum()
    u3, w3 = logit_beta_jacobi(prior.p3.posterior(*d.p3), P3_NODES).rule()
    u0, w0 = logit_beta_jacobi(prior.p0.posterior(*d.p0), P0_NODES).rule()
    expected = 0.0
    for j, share in zip(atoms, post, strict=True):
        g, t = gamma[j], theta[j]
        for p3, a in zip(special.expit(u3), w3, strict=True):
            for p0, b in zip(special.expit(u0), w0, strict=True):
                chain = RiskChain.from_parameters(
                    SPACE, alpha=g * t, beta=g * (1 - t), p0=float(p0), p3=float(p3)
                )
                expected += share * a * b * exit_analysis(chain).h0
    result = vehicle_h0(prior, d, seed=1)
    assert result.mean == pytest.approx(expected, rel=1e-10)
    assert result.q05 <= result.mean <= result.q95


def test_grid_error_bounds_the_change_to_an_eightfold_grid() -> None:
    # The stated error (the change from the unrefined grid to the 4x one) holds against the
    # 8x grid for 95% of vehicles; 1e-13 relative of slack for sums that agree to rounding.
    prior = small_prior("smooth")
    data = [PartCounts.of(counts) for counts in small_fleet().counts]
    held = []
    for i, d in enumerate(data):
        four = vehicle_h0(prior, d, seed=i, n_draws=10)
        eight = vehicle_h0(prior, d, seed=i, refinement=8, n_draws=10)
        held.append(abs(eight.mean - four.mean) <= four.grid_error + 1e-13 * four.mean)
    assert np.mean(held) >= 0.95
    assert any(vehicle_h0(prior, d, seed=0, n_draws=10).local for d in data)


@pytest.mark.parametrize("kind", ["npmle", "smooth"])
def test_moment_matched_betas_have_the_grid_moments(kind: str) -> None:
    prior = small_prior(kind)
    for name, values in (("gamma", prior.grid.gamma), ("theta", prior.grid.theta)):
        mean = float(np.sum(prior.weights * values))
        variance = float(np.sum(prior.weights * (values - mean) ** 2))
        beta = prior.moment_beta(name)  # type: ignore[arg-type]
        s = beta.a + beta.b
        assert beta.mean == pytest.approx(mean, rel=1e-12)
        assert beta.a * beta.b / (s * s * (s + 1)) == pytest.approx(variance, rel=1e-9)
        assert prior.buhlmann_k(name) == pytest.approx(s, rel=1e-12)  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["npmle", "smooth"])
def test_homogeneous_fleet_is_recovered(kind: str) -> None:
    # 120 alike vehicles of 5 trips (about 500 gamma trials each): the prior's mean within
    # 0.01 of the truth and its spread a small fraction of it (k over 100).
    rng = np.random.default_rng(3)
    chain = RiskChain.from_parameters(SPACE, alpha=0.06, beta=0.24, p0=0.8, p3=0.1)
    data = [
        PartCounts.of(simulate_trips(chain, 5, seed=int(rng.integers(2**32))).counts())
        for _ in range(120)
    ]
    prior = fit_grid_prior(SPACE, data, kind=kind)  # type: ignore[arg-type]
    assert prior.moment_beta("gamma").mean == pytest.approx(0.30, abs=0.01)
    assert prior.moment_beta("theta").mean == pytest.approx(0.20, abs=0.01)
    assert prior.buhlmann_k("gamma") > 100
    assert prior.buhlmann_k("theta") > 100


@pytest.mark.xfail(
    reason="the smooth prior chosen by approximate leave-one-out misses two targets here: "
    "thin balance 0.794 (target 0.8..1.25) and 20+ squared error 1.25x the MLE's (1.1)",
    strict=True,
)
def test_smooth_prior_balances_covers_and_beats_the_mle_on_the_uniform_fleet() -> None:
    # The uniform fleet, seed 1, of full size: the targets set for the smooth prior.
    fleet = check_fleet("uniform", 1)
    figures = compare(fleet, "smooth", mle_h0(fleet))
    assert 0.8 <= figures.thin_balance <= 1.25
    assert 0.75 <= figures.new_balance <= 1.33
    assert 0.85 <= figures.thin_coverage <= 0.95
    assert figures.thin_mse_ratio <= 0.7
    assert figures.thick_mse_ratio <= 1.1


def test_factored_units_pool_and_multiply_to_the_grid_likelihoods() -> None:
    # Each pooled unit's outer product is its vehicles' likelihood on the grid (up to a
    # scale), and the multiplicities count every vehicle once.
    data = [PartCounts.of(counts) for counts in small_fleet().counts]
    data = data + data[:7]  # seven vehicles twice: pooled
    prior = small_prior("smooth")
    units = factored_units(prior.grid, data)
    assert units.multiplicity.sum() == len(data)
    full = prior.grid.log_likelihoods(data)
    pairs = [d.gamma + d.theta for d in data]
    keys = sorted(set(pairs))
    assert len(keys) == units.multiplicity.size
    for row, key in enumerate(keys):
        i = pairs.index(key)
        with np.errstate(divide="ignore"):
            outer = np.log(units.along_u[row][:, None] * units.along_v[row][None, :])
        shift = outer - full[i]
        normal = outer > -600.0  # away from subnormal factors, which lose digits
        assert np.ptp(shift[normal]) == pytest.approx(0.0, abs=1e-8)
        assert units.multiplicity[row] == pairs.count(key)


def test_approximate_leave_one_out_tracks_refits() -> None:
    # The first-order leave-one-out marginal log-likelihood against refitting without each
    # of 40 units in turn (the reference), at a light and a heavy penalty: within 5% of the
    # refits' sum (measured: optimistic by up to 4% here, so it leans toward less
    # smoothing), and it ranks the two penalties as the refits do.
    fleet = check_fleet("mixture", 2, thin=30, thick=10)
    data = [PartCounts.of(counts) for counts in fleet.counts]
    grid = ParameterGrid.covering(SPACE, data, points=20)
    units = factored_units(grid, data)
    scores, exact = [], []
    for penalty in (1e-1, 1e-4):
        problem = log_spline._Problem.of(units, grid.logit_gamma, grid.logit_theta, 8, 3)
        start = problem.gaussian_start(grid.logit_gamma, grid.logit_theta)
        c, score = problem.fit(start, penalty)
        total = 0.0
        for i in range(units.multiplicity.size):
            keep = np.flatnonzero(np.arange(units.multiplicity.size) != i)
            left = log_spline._Problem.of(
                units.subset(keep), grid.logit_gamma, grid.logit_theta, 8, 3
            )
            c_i, _ = left.fit(c, penalty)
            w = left.weights(c_i)
            total += float(np.log(units.along_u[i] @ w @ units.along_v[i]))
        scores.append(score)
        exact.append(total)
    for score, total in zip(scores, exact, strict=True):
        assert score == pytest.approx(total, rel=0.05)
    assert (scores[0] > scores[1]) == (exact[0] > exact[1])


def test_difference_penalty_vanishes_on_quadratics() -> None:
    # Third differences are blind to quadratic coefficients (a cubic B-spline basis holds a
    # quadratic exactly), so heavy smoothing pulls log g toward a Gaussian shape.
    x = np.arange(10.0)
    r = log_spline.difference_penalty(10, 3)
    for coefficients in (np.ones(10), x, x**2 - 3 * x):
        assert coefficients @ r @ coefficients == pytest.approx(0.0, abs=1e-9)
    assert (x**3) @ r @ (x**3) > 1.0
