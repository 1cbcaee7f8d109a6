"""A vehicle's posterior as a quote prices it (models.posterior) against independent
references: a million seeded draws through the chain's own bands, closed forms where the
posterior is narrow or only one part is uncertain, a much finer rule, and properties."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import integrate, special, stats

from models import (
    MAX_RULE_POINTS,
    TARGET_RELATIVE_ERROR,
    BetaPrior,
    FleetPrior,
    InvalidParameterError,
    LogisticP0,
    P0Model,
    PricingPosterior,
    QuadratureNodes,
    RiskChain,
    StateSpace,
    TransitionCounts,
    VehiclePosterior,
    exit_analysis,
)
from models.chain import chain_bands, chain_log_ratios
from models.exit import exit_probabilities_from_zero, log_ruin_sum
from models.quadrature import beta_quadrature

SPACE = StateSpace.from_config()


def vehicle(
    gamma: tuple[float, float],
    theta: tuple[float, float],
    p3: tuple[float, float],
    p0: tuple[float, float],
) -> VehiclePosterior:
    return VehiclePosterior(
        gamma=BetaPrior(*gamma),
        theta=BetaPrior(*theta),
        p3=BetaPrior(*p3),
        p0=BetaPrior(*p0),
        credibility={},
    )


#: Two trips under a fleet prior: Z of a half or less for every part but p0.
THIN = vehicle((26.0, 74.0), (18.0, 16.0), (5.0, 330.0), (340.0, 40.0))
#: No data: the fleet prior itself.
NEW = vehicle((6.0, 14.0), (10.0, 10.0), (3.0, 300.0), (90.0, 10.0))
#: Hours of driving.
THICK = vehicle((3000.0, 7000.0), (1500.0, 1500.0), (300.0, 30000.0), (27000.0, 3000.0))
#: A thin vehicle's logistic p0: intercept se 0.25, slope se 0.006 per veh/km, correlated.
LOGISTIC = LogisticP0(
    intercept=2.5,
    slope_per_veh_per_km=-0.02,
    intercept_se=0.25,
    slope_se=0.006,
    intercept_slope_cov=-0.0012,
)
SHARES = (0.6, 0.4)
DENSITIES = (15.0, 45.0)


def pricing(
    posterior: VehiclePosterior,
    *,
    logistic: bool = False,
    shares: Sequence[float] = SHARES,
    alpha: float | None = None,
    beta: float | None = None,
) -> PricingPosterior:
    return PricingPosterior(
        SPACE,
        posterior,
        shares,
        densities_veh_per_km=DENSITIES[: len(shares)] if logistic else None,
        p0_model=LOGISTIC if logistic else None,
        alpha=alpha,
        beta=beta,
    )


def reference_draws(
    model: PricingPosterior, n: int, *, seed: int
) -> tuple[NDArray[np.float64], NDArray[np.float64], int]:
    """(X per kept draw, h per item and kept draw, draws rejected) by the plain route: each
    part drawn by numpy (the logistic's (a, b) by multivariate_normal on its covariance), the
    chain's own bands with row 0 from p0 and p3 (chain_bands), and h0 per item by
    exit_probabilities_from_zero; overrides applied, draws with alpha + beta > 1 dropped.
    Nothing of models.posterior is used."""
    rng = np.random.default_rng(seed)
    post, shares = model.posterior, np.array(model.shares)
    chunks_x, chunks_h, rejected = [], [], 0
    for size in [250_000] * (n // 250_000) + [n % 250_000]:
        if size == 0:
            continue
        g = rng.beta(post.gamma.a, post.gamma.b, size)
        t = rng.beta(post.theta.a, post.theta.b, size)
        p3 = rng.beta(post.p3.a, post.p3.b, size)
        if model.p0_model is None:
            p0 = np.repeat(rng.beta(post.p0.a, post.p0.b, size)[:, None], shares.size, axis=1)
        else:
            m = model.p0_model
            cov = [
                [m.intercept_se**2, m.intercept_slope_cov],
                [m.intercept_slope_cov, m.slope_se**2],
            ]
            ab = rng.multivariate_normal([m.intercept, m.slope_per_veh_per_km], cov, size)
            p0 = special.expit(ab[:, :1] + ab[:, 1:] * np.array(model.densities_veh_per_km))
        alpha = model.alpha_scale * g * t if model.alpha is None else np.full(size, model.alpha)
        beta = g * (1 - t) if model.beta is None else np.full(size, model.beta)
        ok = alpha + beta <= 1.0
        rejected += int(size - ok.sum())
        h = np.column_stack(
            [
                exit_probabilities_from_zero(
                    *chain_bands(
                        SPACE,
                        alpha[ok],
                        beta[ok],
                        (1 - p3[ok]) * p0[ok, j],
                        (1 - p3[ok]) * (1 - p0[ok, j]),
                        p3[ok],
                    )[:2]
                )
                for j in range(shares.size)
            ]
        )
        chunks_h.append(h)
        chunks_x.append(h @ shares)
    return np.concatenate(chunks_x), np.concatenate(chunks_h), rejected


def h0_at(alpha: float, beta: float, p0: float, p3: float) -> float:
    """h0 of one chain by the O(D) solver."""
    chain = RiskChain.from_parameters(SPACE, alpha=alpha, beta=beta, p0=p0, p3=p3)
    return exit_analysis(chain).h0


# --- the moments ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("posterior", "logistic"),
    [(THIN, False), (THIN, True), (NEW, True), (THICK, False)],
    ids=["thin", "thin-logistic", "new-logistic", "thick"],
)
def test_the_moments_are_a_million_draws_moments(
    posterior: VehiclePosterior, logistic: bool
) -> None:
    """E[X], each E[h_j] and Var(X) against 10^6 draws: within four of the draws' standard
    errors (the variance's from their fourth central moment) plus the rule's stated error,
    which is below 1%. A correct rule fails with probability about 1e-4 per figure."""
    model = pricing(posterior, logistic=logistic)
    got = model.frequency()
    assert got.relative_error < 0.01
    assert got.feasible_share == 1.0
    x, h, rejected = reference_draws(model, 10**6, seed=11)
    assert rejected == 0
    n = x.size
    assert abs(got.mean - x.mean()) <= 4 * x.std() / math.sqrt(n) + got.relative_error * got.mean
    for j in range(len(SHARES)):
        se = h[:, j].std() / math.sqrt(n)
        assert abs(got.item_means[j] - h[:, j].mean()) <= 4 * se + got.relative_error * got.mean
    variance = x.var()
    se_variance = math.sqrt((np.mean((x - x.mean()) ** 4) - variance**2) / n)
    assert abs(got.variance - variance) <= 4 * se_variance + got.variance_relative_error * variance


def test_a_narrow_posterior_is_h0_at_its_mean() -> None:
    """Every part with a + b = 10^12 (sd about 5e-7 of each mean): E[X] is h0 at the means
    to 1e-6 (the mean moves by O(sd^2) = 1e-13 relative, the rounding of 1e12-sized Beta
    parameters allows 1e-9), Var(X) is about (dh/dtheta sd)^2 ~ 1e-18, and the band
    collapses onto h0 too (its draws spread by about 1e-5 relative: h0 moves some ten times
    faster than each part)."""
    k = 1e12
    narrow = vehicle((0.3 * k, 0.7 * k), (0.5 * k, 0.5 * k), (0.1 * k, 0.9 * k), (0.8 * k, 0.2 * k))
    expected = h0_at(0.15, 0.15, 0.8, 0.1)
    model = PricingPosterior(SPACE, narrow, (1.0,))
    got = model.frequency()
    assert got.mean == pytest.approx(expected, rel=1e-6)
    assert got.item_means[0] == pytest.approx(expected, rel=1e-6)
    assert 0.0 <= got.variance < (1e-4 * expected) ** 2
    band = model.band([7])
    for q in (band.q05, band.q50, band.q95):
        assert q == pytest.approx(expected, rel=1e-4)


def test_a_logistic_without_spread_is_h0_at_each_density() -> None:
    """Zero standard errors: p0_j = expit(a + b k_j) exactly, and with gamma, theta, p3
    narrow, E[h_j] is each item's h0 and E[X] their share-weighted sum (to 1e-6)."""
    k = 1e12
    narrow = vehicle((0.3 * k, 0.7 * k), (0.5 * k, 0.5 * k), (0.1 * k, 0.9 * k), (1.0, 1.0))
    exact = LogisticP0(2.0, -0.03, 0.0, 0.0, 0.0)
    model = PricingPosterior(SPACE, narrow, SHARES, densities_veh_per_km=DENSITIES, p0_model=exact)
    got = model.frequency()
    expected = [h0_at(0.15, 0.15, float(special.expit(2.0 - 0.03 * d)), 0.1) for d in DENSITIES]
    np.testing.assert_allclose(got.item_means, expected, rtol=1e-6)
    assert got.mean == pytest.approx(float(np.dot(SHARES, expected)), rel=1e-6)


def test_the_mean_is_the_share_weighted_item_means() -> None:
    """E[X] = sum_j s_j E[h_j] (linearity; 1e-14 for the sums' rounding); a Beta p0 is the
    same in every item, so its items agree."""
    logistic = pricing(THIN, logistic=True).frequency()
    assert logistic.mean == pytest.approx(float(np.dot(SHARES, logistic.item_means)), rel=1e-14)
    assert logistic.item_means[1] > logistic.item_means[0]  # p0 falls with density, h0 rises
    beta = pricing(THIN).frequency()
    assert beta.item_means[0] == beta.item_means[1] == pytest.approx(beta.mean, rel=1e-14)


@pytest.mark.parametrize(
    "posterior",
    [
        THIN,
        NEW,
        THICK,
        vehicle((1.5, 3.5), (2.0, 2.0), (1.2, 100.0), (8.0, 2.0)),  # a diffuse prior alone
        vehicle((30.0, 300.0), (5.0, 30.0), (10.0, 1000.0), (300.0, 30.0)),  # h0 near 3e-8
    ],
    ids=["thin", "new", "thick", "diffuse", "rare"],
)
@pytest.mark.parametrize("logistic", [False, True], ids=["beta-p0", "logistic-p0"])
def test_the_stated_error_bounds_the_error(posterior: VehiclePosterior, logistic: bool) -> None:
    """The default rule against one with 4 times the nodes in every dimension (16 times in
    gamma x theta): the stated error (the change from half the nodes) is below 1% and above
    the actual error (the finer rule is taken as exact: Gauss rules converge fast, so its
    own error is orders of magnitude below the default's)."""
    model = pricing(posterior, logistic=logistic)
    got = model.frequency()
    fine = model.frequency(nodes=QuadratureNodes(48, 32, 24, 16), max_refinements=0)
    assert got.relative_error < 0.01
    assert abs(got.mean - fine.mean) <= max(got.relative_error, 1e-13) * fine.mean
    assert abs(got.variance - fine.variance) <= max(got.variance_relative_error, 1e-12) * (
        fine.variance
    )


def test_the_rule_is_refined_until_its_error_meets_the_target() -> None:
    """A target the default rule misses doubles its nodes (at most twice here); each
    doubling cuts the stated error, and the result stays within it of a much finer rule."""
    diffuse = pricing(vehicle((1.0, 3.0), (1.0, 1.0), (1.0, 100.0), (2.0, 1.0)))
    default = diffuse.frequency(max_refinements=0)
    refined = diffuse.frequency(target_relative_error=1e-6)
    assert default.relative_error > 1e-6
    assert refined.nodes == QuadratureNodes().doubled().doubled()
    assert refined.relative_error < default.relative_error / 10
    fine = diffuse.frequency(nodes=QuadratureNodes(128, 64, 32, 4), max_refinements=0)
    assert abs(refined.mean - fine.mean) <= refined.relative_error * fine.mean


def test_a_refinement_over_the_bound_on_points_is_not_made_and_says_so() -> None:
    """100 traffic items with a logistic p0, on a posterior whose rule does not meet the
    target, took 19 s and 4 GB refined twice (128 times the points each time). A rule is
    refined only to one of at most `max_points` (`rule_points`): this one keeps its first rule,
    states that rule's error, and says that it wanted more."""
    extreme = vehicle((0.1, 0.1), (2.0, 1e6), (1e6, 2.0), (2.0, 2.0))
    densities = [5.0 + 5.0 * index for index in range(100)]
    model = PricingPosterior(
        SPACE, extreme, shares=[0.01] * 100, densities_veh_per_km=densities, p0_model=LOGISTIC
    )
    got = model.frequency()
    assert got.capped
    assert got.nodes == QuadratureNodes()
    assert model.rule_points(QuadratureNodes().doubled()) > MAX_RULE_POINTS
    first = model.frequency(max_refinements=0)
    assert (got.mean, got.relative_error) == (first.mean, first.relative_error)
    assert got.relative_error > TARGET_RELATIVE_ERROR
    # One traffic item: the first refinement fits (1/100 of the points), the second not.
    one = PricingPosterior(
        SPACE, extreme, shares=[1.0], densities_veh_per_km=[20.0], p0_model=LOGISTIC
    ).frequency()
    assert (one.capped, one.nodes) == (True, QuadratureNodes().doubled())


def test_a_rules_points_count_its_tensor_and_its_matrices() -> None:
    """A Beta p0's one column stands for every item; a logistic p0 has its points per item;
    an override that cuts the posterior adds a theta matrix per gamma node."""
    nodes = QuadratureNodes()
    beta_p0 = pricing(THIN, shares=[0.25] * 4)
    assert beta_p0.rule_points(nodes) == pricing(THIN, shares=[1.0]).rule_points(nodes)
    assert beta_p0.rule_points(nodes) >= 12 * 12 * 8 * 6
    logistic = PricingPosterior(
        SPACE, THIN, shares=SHARES, densities_veh_per_km=DENSITIES, p0_model=LOGISTIC
    )
    assert logistic.rule_points(nodes) >= 12 * 12 * 8 * 16 * 2
    cut = pricing(THIN, beta=0.7)  # gamma above 0.3 meets it only with theta high enough
    assert cut.rule_points(nodes) > beta_p0.rule_points(nodes) + 12**3


def test_p0_and_p3_at_their_means_are_off_by_more_than_one_percent_for_a_thin_vehicle() -> None:
    """The decision of docs/model.md, section 10 (integrate p0 and p3, or take their means): for
    small h0, h0 ~ (1 - p3) / p3, and E[(1 - p3) / p3] = b / (a - 1) against b / a at the mean, so
    the plug-in is low by about 1 / a: 20% for THIN's p3 ~ Beta(5, 330), 0.3% for THICK's Beta(300,
    30000) (checked to 10% of themselves: h0 of 3e-3 bends the limit). A thin vehicle's logistic p0
    at its MLE (the same rule, the covariance set to 0) is low by more than 1% too. So both are
    integrated."""

    def at_means(posterior: VehiclePosterior) -> float:
        return posterior_mean_h0(
            SPACE, posterior.gamma, posterior.theta, p0=posterior.p0.mean, p3=posterior.p3.mean
        ).value

    thin = pricing(THIN).frequency().mean
    assert 1 - at_means(THIN) / thin == pytest.approx(1 / THIN.p3.a, rel=0.1)
    thick = pricing(THICK).frequency().mean
    assert 1 - at_means(THICK) / thick == pytest.approx(1 / THICK.p3.a, rel=0.1)
    assert abs(1 - at_means(THICK) / thick) < 0.01
    spread = pricing(THIN, logistic=True, shares=(1.0,)).frequency().mean
    exact = LogisticP0(LOGISTIC.intercept, LOGISTIC.slope_per_veh_per_km, 0.0, 0.0, 0.0)
    at_mle = PricingPosterior(
        SPACE, THIN, (1.0,), densities_veh_per_km=(15.0,), p0_model=exact
    ).frequency()
    assert 1 - at_mle.mean / spread > 0.01


def test_with_one_part_uncertain_the_mean_is_a_one_dimensional_integral() -> None:
    """All else narrow (a + b = 10^12), E[h0] is the integral of the solver's h0 over one
    part's Beta density, by scipy's adaptive quad (to 1e-10): within the stated error, which
    is below 1%. And Jensen: h0
    ~ C (1 - p3) / p3 is convex in p3, so E[h0] lies above the plug-in, by a / (a - 1) in
    the small-h0 limit (4/3 for a = 4; 2% allows for h0 near 1e-3); h0 = q / (q + K) is
    concave in q = 1 - p0, so E[h0] lies below it, by about h0 cv(q)^2 (1.3e-3 here)."""
    k = 1e12
    gamma, theta = (0.3 * k, 0.7 * k), (0.5 * k, 0.5 * k)

    def one_part(h: Callable[[float], float], a: float, b: float) -> float:
        def integrand(x: float) -> float:
            return h(x) * float(stats.beta.pdf(x, a, b))

        mode = (a - 1) / (a + b - 2)
        value, _ = integrate.quad(integrand, 0, 1, points=[mode], limit=500, epsrel=1e-10)
        return float(value)

    wide_p3 = vehicle(gamma, theta, (4.0, 400.0), (0.8 * k, 0.2 * k))
    result = PricingPosterior(SPACE, wide_p3, (1.0,)).frequency()
    reference = one_part(lambda p3: h0_at(0.15, 0.15, 0.8, p3), 4.0, 400.0)
    assert result.relative_error < 0.01
    assert abs(result.mean - reference) <= result.relative_error * reference
    plug_in = h0_at(0.15, 0.15, 0.8, 4.0 / 404.0)
    assert result.mean / plug_in == pytest.approx(4.0 / 3.0, rel=0.02)
    wide_p0 = vehicle(gamma, theta, (0.1 * k, 0.9 * k), (8.0, 2.0))
    result = PricingPosterior(SPACE, wide_p0, (1.0,)).frequency()
    reference = one_part(lambda p0: h0_at(0.15, 0.15, p0, 0.1), 8.0, 2.0)
    assert result.relative_error < 0.01
    assert abs(result.mean - reference) <= result.relative_error * reference
    plug_in = h0_at(0.15, 0.15, 0.8, 0.1)
    assert plug_in * (1 - 3e-3) < reference < plug_in


def test_the_thin_vehicles_mean_is_far_above_its_plug_in() -> None:
    """h0 grows like alpha^(D-c): over the whole thin posterior E[X] is several times h0 at
    the posterior means, and thick data bring the two within 2% (THICK's p3 alone adds
    1 / a = 0.3%, gamma and theta's 0.5% sd through alpha^6 about as much again)."""

    def plug_in(posterior: VehiclePosterior) -> float:
        gamma, theta = posterior.gamma.mean, posterior.theta.mean
        return h0_at(gamma * theta, gamma * (1 - theta), posterior.p0.mean, posterior.p3.mean)

    assert pricing(THIN).frequency().mean > 2 * plug_in(THIN)
    assert pricing(THICK).frequency().mean == pytest.approx(plug_in(THICK), rel=0.02)


# --- overrides -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("posterior", "alpha", "beta"),
    [(THIN, 0.02, None), (NEW, None, 0.5), (THIN, 0.05, 0.3)],
    ids=["alpha", "beta", "both"],
)
def test_an_override_keeps_the_other_parameters_marginal(
    posterior: VehiclePosterior, alpha: float | None, beta: float | None
) -> None:
    """alpha fixed, beta = gamma (1 - theta) under the joint posterior (its marginal); beta
    fixed, alpha = gamma theta; both, a point with p3 and p0 still integrated: each against
    10^6 draws of that marginal, within four standard errors plus the stated error."""
    model = pricing(posterior, alpha=alpha, beta=beta)
    got = model.frequency()
    x, _, rejected = reference_draws(model, 10**6, seed=12)
    assert rejected < 100  # under 1e-4 of the posterior is cut off here
    assert got.feasible_share == pytest.approx(1.0 - rejected / 10**6, abs=1e-4)
    se = x.std() / math.sqrt(x.size)
    assert abs(got.mean - x.mean()) <= 4 * se + got.relative_error * got.mean
    assert got.relative_error < 0.01


@pytest.mark.parametrize("beta", [None, 0.6])
def test_a_scaled_alpha_keeps_the_posteriors_spread(beta: float | None) -> None:
    """alpha = s gamma theta, s = 1/2 (the what-if of a kit that halves errors): E[X] against
    10^6 plain draws, within four standard errors plus the stated error; with beta = 0.6
    fixed as well, the feasible part (s gamma theta <= 0.4) is cut as for an override. Below
    the plug-in's drop: fixing alpha at half its mean gives another (lower) figure."""
    wide = vehicle((16.0, 24.0), (3.0, 9.0), (5.0, 330.0), (340.0, 40.0))
    model = PricingPosterior(SPACE, wide, SHARES, beta=beta, alpha_scale=0.5)
    got = model.frequency()
    x, _, rejected = reference_draws(model, 10**6, seed=14)
    assert got.feasible_share == pytest.approx(1.0 - rejected / 10**6, abs=0.02)
    se = x.std() / math.sqrt(x.size)
    assert abs(got.mean - x.mean()) <= 4 * se + got.relative_error * got.mean
    assert got.relative_error < 0.01
    if beta is None:
        assert rejected == 0  # s <= 1 never makes a point infeasible
        unscaled = PricingPosterior(SPACE, wide, SHARES).frequency().mean
        fixed = PricingPosterior(
            SPACE, wide, SHARES, alpha=0.5 * wide.gamma.mean * wide.theta.mean
        ).frequency()
        assert got.mean < unscaled
        assert abs(fixed.mean - got.mean) > 10 * se  # another question, another figure


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"alpha_scale": 0.0}, "alpha_scale"),
        ({"alpha_scale": 1.5}, "alpha_scale"),
        ({"alpha_scale": math.nan}, "alpha_scale"),
        ({"alpha_scale": 0.5, "alpha": 0.1}, "alpha_scale"),
    ],
)
def test_a_bad_alpha_scale_is_refused(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        PricingPosterior(SPACE, THIN, SHARES, **kwargs)  # type: ignore[arg-type]
    assert raised.value.field == field


def test_an_override_that_cuts_the_posterior_conditions_on_the_feasible_part() -> None:
    """alpha = 0.6 while beta = gamma (1 - theta) is about 0.3 +- 0.1: some 14% of the
    posterior has alpha + beta > 1. The rule renormalises over its feasible nodes; the
    draws reject and count. Against 10^6 draws: the conditional mean within four standard
    errors plus the stated error (an indicator cut through the grid slows the rule, and
    the stated error shows it), the feasible mass within 0.02 (the rule's weights are no
    quadrature of an indicator, only its estimate), and the band's rejected share within
    four binomial standard errors of the draws'."""
    wide = vehicle((16.0, 24.0), (3.0, 9.0), (5.0, 330.0), (340.0, 40.0))
    model = pricing(wide, alpha=0.6)
    got = model.frequency()
    x, _, rejected = reference_draws(model, 10**6, seed=13)
    p_infeasible = rejected / 10**6
    assert 0.05 < p_infeasible < 0.3
    assert got.feasible_share == pytest.approx(1 - p_infeasible, abs=0.02)
    se = x.std() / math.sqrt(x.size)
    assert abs(got.mean - x.mean()) <= 4 * se + got.relative_error * got.mean
    band = model.band([1, 2])
    se_share = math.sqrt(p_infeasible * (1 - p_infeasible) / band.n_draws)
    assert band.rejected_share == pytest.approx(p_infeasible, abs=4 * se_share)


def test_the_band_counts_exactly_the_draws_it_rejects() -> None:
    """Replaying the band's Generator (gamma, then theta first, as documented) gives the
    infeasible draws one by one: the count is theirs, and the band's quantiles are those of
    the kept draws alone."""
    wide = vehicle((16.0, 24.0), (3.0, 9.0), (5.0, 330.0), (340.0, 40.0))
    model = pricing(wide, alpha=0.6)
    band = model.band([4, 5, 6], n_draws=3000)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([4, 5, 6])))
    g = rng.beta(16.0, 24.0, size=3000)
    t = rng.beta(3.0, 9.0, size=3000)
    assert band.n_draws == 3000
    assert band.n_rejected == int(np.count_nonzero(0.6 + g * (1 - t) > 1.0))
    assert band.n_rejected > 0


def test_an_override_no_posterior_point_can_meet_is_refused() -> None:
    """beta is 0.89 +- 0.01 under this posterior, so alpha = 0.9 is infeasible everywhere;
    both given and summing past 1 is refused when the posterior is built."""
    heavy = vehicle((900.0, 100.0), (1.0, 99.0), (5.0, 330.0), (340.0, 40.0))
    model = pricing(heavy, alpha=0.9)
    with pytest.raises(InvalidParameterError) as raised:
        model.frequency()
    assert raised.value.field == "alpha"
    with pytest.raises(InvalidParameterError, match="alpha"):
        model.band([1])
    with pytest.raises(InvalidParameterError) as raised:
        pricing(THIN, alpha=0.6, beta=0.5)
    assert raised.value.field == "beta"


def test_an_override_works_for_a_vehicle_without_data() -> None:
    """No counts: the posterior is the prior, and alpha = 0.02 keeps beta's prior marginal
    (checked against 10^6 draws as above); alpha = 0 makes the accident unreachable."""
    prior = FleetPrior(
        gamma=BetaPrior(6.0, 14.0),
        theta=BetaPrior(10.0, 10.0),
        p3=BetaPrior(3.0, 300.0),
        p0=BetaPrior(90.0, 10.0),
    )
    posterior = prior.posterior(TransitionCounts.zeros(SPACE))
    assert (posterior.gamma, posterior.theta, posterior.p3, posterior.p0) == (
        prior.gamma,
        prior.theta,
        prior.p3,
        prior.p0,
    )
    model = pricing(posterior, alpha=0.02)
    got = model.frequency()
    x, _, _ = reference_draws(model, 10**6, seed=14)
    se = x.std() / math.sqrt(x.size)
    assert abs(got.mean - x.mean()) <= 4 * se + got.relative_error * got.mean
    never = pricing(posterior, alpha=0.0)
    assert never.frequency().mean == 0.0
    band = never.band([3])
    assert band.q05 == band.q50 == band.q95 == 0.0


# --- the band ------------------------------------------------------------------------------


def test_the_same_seed_gives_the_same_band_and_another_seed_another() -> None:
    model = pricing(THIN, logistic=True)
    first = model.band([1, 42, 3, 7])
    again = model.band([1, 42, 3, 7])
    other = model.band([1, 42, 3, 8])
    assert first == again  # bit for bit
    assert first.q50 != other.q50
    assert first.n_draws == 4000
    assert first.n_rejected == 0
    assert first.q05 <= first.q50 <= first.q95


@pytest.mark.parametrize(("posterior", "logistic"), [(THIN, False), (NEW, True)])
def test_the_band_is_the_posteriors_quantiles(posterior: VehiclePosterior, logistic: bool) -> None:
    """Each of the band's quantiles (4000 draws) against 10^6 draws: the band's 5% point
    must lie between the reference's quantiles at 5% -+ four binomial standard errors of a
    4000-draw quantile's rank (likewise 50% and 95%)."""
    model = pricing(posterior, logistic=logistic)
    band = model.band([9, 9])
    x, _, _ = reference_draws(model, 10**6, seed=15)
    for level, got in ((0.05, band.q05), (0.5, band.q50), (0.95, band.q95)):
        spread = 4 * math.sqrt(level * (1 - level) / band.n_draws)
        low, high = np.quantile(x, [max(level - spread, 0.0), min(level + spread, 1.0)])
        assert low <= got <= high, level


def test_the_band_is_the_quantiles_of_its_documented_draws() -> None:
    """Replaying the documented draw order (gamma, theta, p3, then the logistic's two
    normals) with numpy, X by the chain's own bands and numpy's quantile: the band's figures
    to 1e-12 (two routes to h0, each within a few eps of the solver's)."""
    model = pricing(THIN, logistic=True)
    band = model.band([3, 1, 4], n_draws=1000)
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([3, 1, 4])))
    g = rng.beta(THIN.gamma.a, THIN.gamma.b, size=1000)
    t = rng.beta(THIN.theta.a, THIN.theta.b, size=1000)
    p3 = rng.beta(THIN.p3.a, THIN.p3.b, size=1000)
    z = rng.standard_normal((1000, 2))
    logits = LOGISTIC.logits(z, np.array(DENSITIES))
    p0 = special.expit(logits)
    h = np.column_stack(
        [
            exit_probabilities_from_zero(
                *chain_bands(
                    SPACE, g * t, g * (1 - t), (1 - p3) * p0[:, j], (1 - p3) * (1 - p0[:, j]), p3
                )[:2]
            )
            for j in range(2)
        ]
    )
    expected = np.quantile(h @ np.array(SHARES), [0.05, 0.5, 0.95])
    np.testing.assert_allclose([band.q05, band.q50, band.q95], expected, rtol=1e-12)


@pytest.mark.parametrize("seed", [-1, [1, -2], [], 1.5, [True], "7"])
def test_seed_material_must_be_non_negative_integers(seed: object) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        pricing(THIN).band(seed)  # type: ignore[arg-type]
    assert raised.value.field == "seed"


def test_one_draw_is_a_band_of_one_point() -> None:
    band = pricing(THIN).band(5, n_draws=1)
    assert band.q05 == band.q50 == band.q95
    with pytest.raises(InvalidParameterError, match="n_draws"):
        pricing(THIN).band(5, n_draws=0)


# --- inputs --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"shares": (0.6, 0.5)}, "shares"),
        ({"shares": ()}, "shares"),
        ({"shares": (1.2, -0.2)}, "shares[0]"),
        ({"shares": (0.5, math.nan, 0.5)}, "shares[1]"),
        ({"densities_veh_per_km": (10.0, 20.0)}, "densities_veh_per_km"),
        ({"p0_model": LOGISTIC}, "densities_veh_per_km"),
        ({"p0_model": LOGISTIC, "densities_veh_per_km": (10.0,)}, "densities_veh_per_km"),
        ({"p0_model": LOGISTIC, "densities_veh_per_km": (10.0, -1.0)}, "densities_veh_per_km[1]"),
        ({"alpha": 1.5}, "alpha"),
        ({"beta": math.inf}, "beta"),
        ({"beta": -0.1}, "beta"),
    ],
)
def test_bad_inputs_are_refused_by_name(kwargs: dict[str, object], field: str) -> None:
    arguments: dict[str, object] = {"shares": SHARES} | kwargs
    with pytest.raises(InvalidParameterError) as raised:
        PricingPosterior(SPACE, THIN, **arguments)  # type: ignore[arg-type]
    assert raised.value.field == field


def test_shares_summing_to_one_within_rounding_are_accepted() -> None:
    model = PricingPosterior(SPACE, THIN, [0.1] * 10)
    assert model.shares == (0.1,) * 10
    assert model.frequency().mean == pytest.approx(pricing(THIN).frequency().mean, rel=1e-12)


def test_a_logistic_p0_comes_from_a_fitted_model_with_a_slope() -> None:
    fitted = P0Model(
        intercept=2.5,
        slope_per_veh_per_km=-0.02,
        intercept_se=0.25,
        slope_se=0.006,
        slope_identifiable=True,
        n_observations=900,
        reference_density_veh_per_km=30.0,
        intercept_slope_cov=-0.0012,
    )
    assert LogisticP0.of(fitted) == LOGISTIC
    intercept_only = P0Model(2.0, 0.0, 0.1, math.nan, False, 900)
    with pytest.raises(InvalidParameterError, match="Beta of p0"):
        LogisticP0.of(intercept_only)
    with pytest.raises(InvalidParameterError) as raised:
        LogisticP0.of(P0Model(2.5, -0.02, 0.25, 0.006, True, 900, 30.0))  # no covariance
    assert raised.value.field == "intercept_slope_cov"
    with pytest.raises(InvalidParameterError, match="not a covariance"):
        LogisticP0(2.5, -0.02, 0.25, 0.006, 0.0016)  # correlation above 1
    with pytest.raises(InvalidParameterError) as raised:
        LogisticP0(2.5, -0.02, -0.25, 0.006, 0.0)
    assert raised.value.field == "intercept_se"


def test_rule_sizes_are_checked() -> None:
    with pytest.raises(InvalidParameterError, match=r"nodes\.p3"):
        QuadratureNodes(p3=0)
    assert QuadratureNodes(gamma_theta=3).halved() == QuadratureNodes(1, 4, 3, 2)


# --- properties ----------------------------------------------------------------------------

_beta_parameter = st.floats(0.5, 1e4)
_part = st.tuples(_beta_parameter, _beta_parameter)


@settings(max_examples=40, deadline=None)
@given(
    parts=st.tuples(_part, _part, st.tuples(st.floats(1.5, 1e4), st.floats(5.0, 1e5)), _part),
    first_share=st.floats(0.0, 1.0),
    logistic=st.booleans(),
    override=st.sampled_from(["none", "alpha", "beta", "both"]),
    value=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**63),
)
# Found by Hypothesis: theta's posterior cut by the override so far into its tail that all but
# a few of its discretised weights underflowed, and Lanczos divided 0 by 0 (NaN, a 500).
@example(
    parts=((8276.0, 2124.0), (5646.0, 2.0), (2.0, 5.0), (1.0, 1.0)),
    first_share=0.0,
    logistic=False,
    override="beta",
    value=0.3125,
    seed=0,
)
def test_the_moments_and_band_are_probabilities_in_order(
    parts: tuple[tuple[float, float], ...],
    first_share: float,
    logistic: bool,
    override: str,
    value: float,
    seed: int,
) -> None:
    """For any posterior, profile and override (alpha or beta up to 0.5; both together are
    feasible, one alone may cut the posterior or exclude all of it): item means and E[X]
    in [0, 1], Var(X) >= 0 and no more than E[X] (X lies in [0, 1]), E[X] their
    share-weighted sum, the feasible share in (0, 1], and the band ordered inside [0, 1]
    with its rejected draws at most all but one."""
    model = pricing(
        vehicle(*parts),
        logistic=logistic,
        shares=(first_share, 1.0 - first_share),
        alpha=value if override in ("alpha", "both") else None,
        beta=value if override in ("beta", "both") else None,
    )
    refused: str | None = None
    try:
        got = model.frequency()
    except InvalidParameterError as error:  # the override fits none of the posterior
        refused = error.field
    if refused is not None:
        assert refused == override
        return
    assert 0.0 < got.feasible_share <= 1.0
    assert np.all((got.item_means >= 0.0) & (got.item_means <= 1.0))
    assert 0.0 <= got.mean <= 1.0
    assert 0.0 <= got.variance <= got.mean * (1.0 + 1e-12)
    assert got.mean == pytest.approx(
        float(np.dot(model.shares, got.item_means)), rel=1e-12, abs=1e-300
    )
    assert math.isfinite(got.relative_error)
    try:
        band = model.band([seed], n_draws=500)
    except InvalidParameterError:  # every draw rejected: only under a deep cut
        assert got.feasible_share < 0.05
        return
    assert 0.0 <= band.q05 <= band.q50 <= band.q95 <= 1.0
    assert band.n_rejected < 500
    if override in ("none", "both"):
        assert band.n_rejected == 0


@settings(max_examples=30, deadline=None)
@given(
    gamma=st.floats(0.05, 0.6),
    theta=st.floats(0.1, 0.9),
    p3=st.floats(0.005, 0.3),
    p0=st.floats(0.5, 0.99),
    seed=st.integers(0, 2**32),
)
def test_a_narrow_posteriors_median_and_mean_are_h0_at_the_mean(
    gamma: float, theta: float, p3: float, p0: float, seed: int
) -> None:
    """Each part with a + b = 10^10 around random means: the band's median and E[X] within
    1e-4 of h0 at the means by the solver (the parts' sd of 1e-5 relative moves h0 by at
    most about D times that)."""
    k = 1e10
    narrow = vehicle(
        (gamma * k, (1 - gamma) * k),
        (theta * k, (1 - theta) * k),
        (p3 * k, (1 - p3) * k),
        (p0 * k, (1 - p0) * k),
    )
    expected = h0_at(gamma * theta, gamma * (1 - theta), p0, p3)
    model = PricingPosterior(SPACE, narrow, (1.0,))
    assert model.band([seed], n_draws=400).q50 == pytest.approx(expected, rel=1e-4)
    assert model.frequency().mean == pytest.approx(expected, rel=1e-4)


# --- E[h0] with p0 and p3 known (moved here from test_credibility) ---------------------------


@dataclass(frozen=True, slots=True)
class PosteriorMeanH0:
    """E[h0] over a posterior of (gamma, theta), and how exactly it was computed."""

    #: E[h0], the accident probability per trip averaged over the parameters' posterior.
    value: float
    #: |Q(n) - Q(n/2)| / Q(n): the change from the rule with half the nodes, an upper bound
    #: on the relative error of `value` (Gauss rules converge fast in n).
    relative_error: float
    #: Nodes per dimension of the tensor rule.
    nodes: int


def posterior_mean_h0(
    space: StateSpace,
    gamma: BetaPrior,
    theta: BetaPrior,
    *,
    p0: float,
    p3: float,
    nodes: int = 48,
) -> PosteriorMeanH0:
    """The tests' reference (docs/model.md, section 10): E[h0] = E[h0(alpha = gamma theta,
    beta = gamma (1 - theta))] for independent Beta posteriors of gamma and theta, p0 and p3
    fixed (known, not integrated), by the tensor Gauss-Jacobi rule of
    `PricingPosterior.frequency` over (gamma, theta) alone: h0 is smooth in (gamma, theta) (a
    ratio of polynomials of degree about D), so the rule converges fast even where h0's
    posterior is heavy-tailed (it grows like alpha^(D-c)), where plain Monte Carlo wanders."""
    if nodes < 2:
        raise InvalidParameterError("nodes", nodes, "must be >= 2")
    for name, value in (("p0", p0), ("p3", p3)):
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise InvalidParameterError(name, value, "must be a probability in [0, 1]")
    with np.errstate(divide="ignore", invalid="ignore"):
        row0 = float(np.log(p3) - np.log((1.0 - p3) * (1.0 - p0)))
    if math.isnan(row0):  # p3 = 0 and p0 = 1: state 0 is never left, nothing is reached
        row0 = math.inf

    def rule(n: int) -> float:
        g, wg = beta_quadrature(gamma, n)
        t, wt = beta_quadrature(theta, n)
        alpha, beta = np.multiply.outer(g, t), np.multiply.outer(g, 1 - t)
        log_odds = log_ruin_sum(chain_log_ratios(space, alpha, beta)) + row0
        # inf + (-inf) only where the accident is unreachable and p3 = 0: h0 = 0 there.
        h0 = special.expit(-np.where(np.isnan(log_odds), np.inf, log_odds))
        return float((wg[:, None] * h0 * wt[None, :]).sum())

    value = rule(nodes)
    coarse = rule(nodes // 2)
    relative_error = abs(value - coarse) / abs(value) if value != 0.0 else 0.0
    return PosteriorMeanH0(value=value, relative_error=relative_error, nodes=nodes)


@pytest.mark.parametrize(
    ("gamma", "theta"),
    [
        (BetaPrior(5.0, 70.0), BetaPrior(4.0, 3.0)),  # a thin vehicle: a few deviations seen
        (BetaPrior(1.5, 12.0), BetaPrior(1.0, 1.0)),  # thinner: the prior nearly alone
        (BetaPrior(400.0, 6000.0), BetaPrior(150.0, 260.0)),  # hours of driving
    ],
)
def test_the_posterior_mean_of_h0_is_a_million_draws_mean(
    gamma: BetaPrior, theta: BetaPrior
) -> None:
    """E[h0] by the quadrature against the mean of 10^6 draws of (gamma, theta), within four
    of the draws' standard errors plus the rule's stated error; the stated error is < 1%."""
    result = posterior_mean_h0(SPACE, gamma, theta, p0=0.9, p3=0.01)
    assert result.relative_error < 0.01
    rng = np.random.default_rng(11)
    g = rng.beta(gamma.a, gamma.b, size=10**6)
    t = rng.beta(theta.a, theta.b, size=10**6)
    up, down, _ = chain_bands(SPACE, g * t, g * (1 - t), 0.99 * 0.9, 0.99 * 0.1, 0.01)
    h0 = exit_probabilities_from_zero(up, down)
    mean, standard_error = h0.mean(), h0.std() / 1000
    assert abs(result.value - mean) <= 4 * standard_error + result.relative_error * mean


def test_the_posterior_mean_of_h0_is_above_its_plug_in_value() -> None:
    """h0 is convex where it matters (it grows like alpha^(D-c)): Jensen puts E[h0] above
    h0 at the posterior means, far above for a thin vehicle, and the two meet as data grow."""
    thin = posterior_mean_h0(SPACE, BetaPrior(5.0, 70.0), BetaPrior(4.0, 3.0), p0=0.9, p3=0.01)
    thick = posterior_mean_h0(SPACE, BetaPrior(5e4, 7e5), BetaPrior(4e4, 3e4), p0=0.9, p3=0.01)

    def plug_in(gamma: BetaPrior, theta: BetaPrior) -> float:
        return h0_at(gamma.mean * theta.mean, gamma.mean * (1 - theta.mean), 0.9, 0.01)

    assert thin.value > 2 * plug_in(BetaPrior(5.0, 70.0), BetaPrior(4.0, 3.0))
    assert thick.value == pytest.approx(plug_in(BetaPrior(5e4, 7e5), BetaPrior(4e4, 3e4)), rel=0.02)


def test_the_posterior_mean_of_h0_at_the_edges_of_p0_and_p3() -> None:
    """p0 = 1 never leaves free driving (h0 = 0), p3 = 0 never ends a trip (h0 = 1), as the
    chain's own closed form says; p0 or p3 outside [0, 1] is refused."""
    gamma, theta = BetaPrior(5.0, 70.0), BetaPrior(4.0, 3.0)
    assert posterior_mean_h0(SPACE, gamma, theta, p0=1.0, p3=0.01).value == 0.0
    assert posterior_mean_h0(SPACE, gamma, theta, p0=0.9, p3=0.0).value == pytest.approx(1.0)
    assert posterior_mean_h0(SPACE, gamma, theta, p0=1.0, p3=0.0).value == 0.0
    with pytest.raises(InvalidParameterError, match="p3"):
        posterior_mean_h0(SPACE, gamma, theta, p0=0.9, p3=1.5)
