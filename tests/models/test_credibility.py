"""Beta priors, conjugate posteriors and the empirical-Bayes fit against independent
references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import optimize, special, stats

from models import InvalidParameterError, StateSpace, TransitionCounts
from models.credibility import (
    MAX_CONCENTRATION,
    PARTS,
    BetaPrior,
    FleetPrior,
    PartCounts,
    beta_binomial_log_likelihood,
    fit_beta_binomial,
    fit_fleet_prior,
    product_median,
)
from models.trip_correlation import PartCorrelation, TripTrials


def test_the_conjugate_update_by_hand() -> None:
    prior = BetaPrior(2.0, 8.0)  # mean 0.2, worth 10 observations
    posterior = prior.posterior(6, 10)
    assert posterior == BetaPrior(8.0, 12.0)
    assert posterior.mean == pytest.approx(0.4)
    assert prior.credibility(10) == pytest.approx(0.5)
    # Buhlmann: Z x (the data's 0.6) + (1 - Z) x (the prior's 0.2)
    assert posterior.mean == pytest.approx(0.5 * 0.6 + 0.5 * 0.2)


@given(
    st.floats(0.01, 1e4),
    st.floats(0.01, 1e4),
    st.integers(1, 10**6).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))),
)
def test_the_posterior_mean_is_the_credibility_weighted_mean(
    a: float, b: float, counts: tuple[int, int]
) -> None:
    k, n = counts
    prior = BetaPrior(a, b)
    z = prior.credibility(n)
    assert 0 < z < 1
    # Exact in rationals; 1e-12 relative covers the float arithmetic of both sides.
    assert prior.posterior(k, n).mean == pytest.approx(
        z * k / n + (1 - z) * prior.mean, rel=1e-12, abs=1e-15
    )


@pytest.mark.parametrize(("a", "b"), [(0.0, 1.0), (1.0, -2.0), (math.inf, 1.0), (1.0, math.nan)])
def test_a_beta_needs_positive_finite_parameters(a: float, b: float) -> None:
    with pytest.raises(InvalidParameterError):
        BetaPrior(a, b)


def test_counts_outside_their_range_are_refused() -> None:
    with pytest.raises(InvalidParameterError, match="successes"):
        BetaPrior(1, 1).posterior(11, 10)
    with pytest.raises(InvalidParameterError, match="trials"):
        BetaPrior(1, 1).credibility(-1)


def fleet(seed: int, units: int, a: float, b: float, trials: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    p = rng.beta(a, b, size=units)
    n = rng.integers(trials // 2, 2 * trials, size=units)
    return rng.binomial(n, p), n


def test_the_marginal_likelihood_is_scipys_beta_binomial() -> None:
    k, n = fleet(1, 50, 2.0, 18.0, 40)
    reference = float(np.sum(stats.betabinom.logpmf(k, n, 2.5, 15.0)))
    assert beta_binomial_log_likelihood(k, n, 2.5, 15.0) == pytest.approx(reference, rel=1e-12)


def test_one_likelihood_serves_the_fleet_prior_and_the_per_state_strength() -> None:
    """`beta_binomial_log_likelihood` replaced the per_state strength's own likelihood (each
    unit's mean m_u fixed, binomial coefficients left out): both formulas as they were written
    are reproduced to 1e-12."""
    k, n = fleet(4, 300, 2.0, 18.0, 40)
    with_coefficients = float(
        np.sum(
            special.gammaln(n + 1)
            - special.gammaln(k + 1)
            - special.gammaln(n - k + 1)
            + special.betaln(k + 2.5, n - k + 15.0)
            - special.betaln(2.5, 15.0)
        )
    )
    assert beta_binomial_log_likelihood(k, n, 2.5, 15.0) == pytest.approx(
        with_coefficients, rel=1e-12
    )
    means = np.random.default_rng(5).uniform(0.05, 0.6, k.size)
    for s in (1e-6, 0.3, 40.0, 1e6):
        a, b = s * means, s * (1.0 - means)
        mean_fixed = float(np.sum(special.betaln(k + a, n - k + b) - special.betaln(a, b)))
        got = beta_binomial_log_likelihood(k, n, a, b, coefficients=False)
        assert got == pytest.approx(mean_fixed, rel=1e-12)


@pytest.mark.parametrize(("seed", "a", "b", "trials"), [(2, 2.0, 18.0, 40), (3, 0.5, 0.5, 10)])
def test_the_fit_is_the_maximum_a_direct_search_finds(
    seed: int, a: float, b: float, trials: int
) -> None:
    """Nelder-Mead on (log a, log b) over scipy's beta-binomial: another parametrisation,
    another optimiser, another likelihood code."""
    k, n = fleet(seed, 200, a, b, trials)
    fit = fit_beta_binomial(k, n)

    def negative(params: np.ndarray) -> float:
        return -float(np.sum(stats.betabinom.logpmf(k, n, *np.exp(params))))

    reference = optimize.minimize(
        negative,
        np.log([1.0, 1.0]),
        method="Nelder-Mead",
        options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 20_000},
    )
    ref_a, ref_b = np.exp(reference.x)
    assert fit.log_likelihood >= -reference.fun - 1e-7
    # The likelihood is flat near its top: 1e-4 relative in the parameters is what both
    # optimisers' tolerances guarantee.
    assert fit.prior.a == pytest.approx(ref_a, rel=1e-4)
    assert fit.prior.b == pytest.approx(ref_b, rel=1e-4)
    assert not fit.capped
    assert fit.n_units == 200


def test_the_fit_recovers_a_simulated_fleets_prior() -> None:
    """400 vehicles drawn from Beta(2, 18) (mean 0.1, concentration 20), 100 to 400 trials
    each. The mean's standard error here is about 0.003 and the concentration's about 15%:
    the bounds are three of them."""
    k, n = fleet(4, 400, 2.0, 18.0, 200)
    fit = fit_beta_binomial(k, n)
    assert fit.prior.mean == pytest.approx(0.1, abs=0.01)
    assert 0.55 * 20 < fit.prior.concentration < 1.45 * 20


def test_a_fleet_of_alike_vehicles_is_capped_and_says_so() -> None:
    rng = np.random.default_rng(5)
    n = np.full(100, 500)
    k = rng.binomial(n, 0.1)  # one p for all: no spread between them beyond the binomial
    fit = fit_beta_binomial(k, n)
    assert fit.capped
    assert fit.prior.concentration == pytest.approx(MAX_CONCENTRATION, rel=1e-6)
    assert fit.prior.mean == pytest.approx(k.sum() / n.sum(), rel=1e-3)


def test_units_without_data_do_not_count_and_too_few_are_refused() -> None:
    k, n = fleet(6, 19, 2.0, 18.0, 40)
    k = np.concatenate([k, np.zeros(30, dtype=np.int64)])
    n = np.concatenate([n, np.zeros(30, dtype=np.int64)])
    with pytest.raises(InvalidParameterError, match="at least 20 units"):
        fit_beta_binomial(k, n)
    assert fit_beta_binomial(k, n, min_units=19).n_units == 19


def test_counts_that_are_not_per_unit_are_refused() -> None:
    with pytest.raises(InvalidParameterError):
        fit_beta_binomial([1, 2], [3])
    with pytest.raises(InvalidParameterError):
        fit_beta_binomial([5] * 20, [3] * 20)


SPACE = StateSpace.from_config()


SPARSE = {
    (0, 0): 900, (0, 1): 60, (0, 10): 15,
    (1, 2): 50, (1, 1): 20, (1, 0): 10,
    (2, 2): 70, (2, 1): 25, (2, 3): 25,
    (3, 2): 24, (3, 4): 1, (4, 3): 1,
}  # fmt: skip


def sparse_counts(scale: int = 1) -> TransitionCounts:
    matrix = np.zeros((11, 11), dtype=np.int64)
    for (i, j), count in SPARSE.items():
        matrix[i, j] = scale * count
    return TransitionCounts.from_matrix(SPACE, matrix, n_trips=15 * scale)


def test_a_vehicles_part_counts_by_hand() -> None:
    """Row 1 (tension): 50 intended, 20 delays, 10 errors; row c = 2: 70 stays (intended), 50
    moves; row 3 (relaxation): 24 intended, 1 error; row 4: 1 intended. So A = 11, B = 20,
    M = 50, N = 145; state 0: 15 ends of 975 moves, 900 stays of the 960 that go on."""
    data = PartCounts.of(sparse_counts())
    assert data == PartCounts(gamma=(81, 226), theta=(11, 31), p3=(15, 975), p0=(900, 960))


def test_a_vehicles_posterior_and_credibility_by_hand() -> None:
    prior = FleetPrior(
        gamma=BetaPrior(2.0, 20.0),
        theta=BetaPrior(1.0, 1.0),
        p3=BetaPrior(1.0, 99.0),
        p0=BetaPrior(9.0, 1.0),
    )
    posterior = prior.posterior(sparse_counts())
    assert posterior.gamma == BetaPrior(83.0, 165.0)
    assert posterior.theta == BetaPrior(12.0, 21.0)
    assert posterior.p3 == BetaPrior(16.0, 1059.0)
    assert posterior.p0 == BetaPrior(909.0, 61.0)
    assert posterior.credibility == pytest.approx(
        {"gamma": 226 / 248, "theta": 31 / 33, "p3": 975 / 1075, "p0": 960 / 970}
    )


def test_a_between_trip_correlation_discounts_the_posteriors_trials_by_hand() -> None:
    """theta's 31 trials came in trips of sizes with sum of squares 341 (say 11, 10, 10):
    with rho = 0.1 they are worth 31 / (1 + (341 / 31 - 1) 0.1) = 15.5; gamma's 226 came as
    counts without trips, in trips of the fleet's 21 trials: 226 / (1 + 20 0.05) = 113."""
    prior = FleetPrior(
        gamma=BetaPrior(2.0, 20.0),
        theta=BetaPrior(1.0, 1.0),
        p3=BetaPrior(1.0, 99.0),
        p0=BetaPrior(9.0, 1.0),
        correlation={
            "gamma": PartCorrelation(rho=0.05, trials_per_trip=21.0),
            "theta": PartCorrelation(rho=0.1, trials_per_trip=5.0),
        },
    )
    posterior = prior.posterior(sparse_counts(), {"theta": TripTrials(31, 341)})
    assert posterior.effective_trials == pytest.approx(
        {"gamma": 113.0, "theta": 15.5, "p3": 975.0, "p0": 960.0}
    )
    assert posterior.gamma.a == pytest.approx(2.0 + 81 / 2)
    assert posterior.gamma.b == pytest.approx(20.0 + 145 / 2)
    assert posterior.theta.a == pytest.approx(1.0 + 11 / 2)
    assert posterior.theta.b == pytest.approx(1.0 + 20 / 2)
    assert posterior.credibility["theta"] == pytest.approx(15.5 / 17.5)
    assert posterior.p3 == BetaPrior(16.0, 1059.0)  # no correlation named: as before


def test_without_a_correlation_the_fleet_fit_and_posterior_are_unchanged() -> None:
    rng = np.random.default_rng(5)
    fleet = [sparse_counts(int(scale)) for scale in rng.integers(1, 6, 30)]
    recorded = [{"gamma": TripTrials(226, 226 * 20)} for _ in fleet]
    plain = fit_fleet_prior(fleet)
    again = fit_fleet_prior(fleet, correlation={}, recorded=recorded)
    assert again.prior == plain.prior
    assert plain.prior.posterior(fleet[0], recorded[0]) == plain.prior.posterior(fleet[0])


def test_a_correlated_fleets_fit_is_the_beta_binomial_of_its_discounted_counts() -> None:
    rng = np.random.default_rng(6)
    fleet = [sparse_counts(int(scale)) for scale in rng.integers(1, 6, 30)]
    correlation = {"theta": PartCorrelation(rho=0.2, trials_per_trip=4.0)}
    fitted = fit_fleet_prior(fleet, correlation=correlation)
    k = np.array([11.0 * c.n_trips / 15 for c in fleet]) / (1 + 3 * 0.2)
    n = np.array([31.0 * c.n_trips / 15 for c in fleet]) / (1 + 3 * 0.2)
    assert fitted.prior.theta == fit_beta_binomial(k, n).prior
    assert fitted.prior.correlation == correlation


def test_a_fleet_prior_is_each_parts_beta_binomial_fit() -> None:
    rng = np.random.default_rng(12)
    fleet = [sparse_counts(int(scale)) for scale in rng.integers(1, 6, size=25)]
    fitted = fit_fleet_prior(fleet)
    for name in PARTS:
        pairs = np.array([PartCounts.of(counts).part(name) for counts in fleet])
        alone = fit_beta_binomial(pairs[:, 0], pairs[:, 1])
        assert fitted.fits[name] == alone
        assert fitted.prior.part(name) == alone.prior
    # Every vehicle here has the same proportions: each part runs to the cap, and says so.
    assert all(fit.capped for fit in fitted.fits.values())


def test_a_fleet_prior_needs_twenty_vehicles_with_data_for_each_part() -> None:
    no_deviations = np.zeros((11, 11), dtype=np.int64)
    no_deviations[0, 0], no_deviations[0, 1], no_deviations[1, 2], no_deviations[2, 2] = 50, 5, 5, 9
    quiet = TransitionCounts.from_matrix(SPACE, no_deviations, n_trips=1)
    fleet = [sparse_counts()] * 19 + [quiet] * 10  # theta: A + B = 0 for the quiet ten
    with pytest.raises(InvalidParameterError, match="theta") as raised:
        fit_fleet_prior(fleet)
    assert raised.value.field == "theta"
    assert fit_fleet_prior(fleet, min_units=19).fits["theta"].n_units == 19


@pytest.mark.parametrize(
    ("first", "second"),
    [
        (BetaPrior(3.0, 7.0), BetaPrior(2.0, 4.0)),
        (BetaPrior(0.5, 30.0), BetaPrior(0.7, 0.9)),  # singular densities at both ends
        (BetaPrior(300.0, 700.0), BetaPrior(2000.0, 4000.0)),
    ],
)
def test_product_median_splits_simulated_products_in_half(
    first: BetaPrior, second: BetaPrior
) -> None:
    rng = np.random.default_rng(20261218)
    n = 1_000_000
    products = rng.beta(first.a, first.b, n) * rng.beta(second.a, second.b, n)
    below = float(np.mean(products <= product_median(first, second)))
    # The share of draws below the true median is binomial(n, 1/2) / n: 4 standard errors.
    assert abs(below - 0.5) < 4 * math.sqrt(0.25 / n)


def test_product_median_with_a_point_second_factor_is_a_scaled_beta_median() -> None:
    # Y concentrated at 0.25 (sd 4e-7): X Y's median is 0.25 times X's, to Y's spread.
    first, second = BetaPrior(3.0, 7.0), BetaPrior(0.25e12, 0.75e12)
    expected = 0.25 * special.betaincinv(first.a, first.b, 0.5)
    assert product_median(first, second) == pytest.approx(expected, rel=1e-5)


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")
def test_product_median_of_a_factor_near_1_is_the_monte_carlo_median() -> None:
    # Beta(1e5, 0.5) puts most of its mass within 1e-16 of 1, where a quadrature node rounded
    # onto x = 1 made log1p(-x) a math domain error (a 500 for every quote under such a prior).
    # QUADPACK warns that it cannot reach its 1e-11 there; the median is still right to the
    # Monte Carlo's resolution, which is what this checks.
    first = second = BetaPrior(1e5, 0.5)
    median = product_median(first, second)
    rng = np.random.default_rng(7)
    samples = rng.beta(first.a, first.b, 400_000) * rng.beta(second.a, second.b, 400_000)
    # The sample CDF at the true median is 0.5 within 5 standard errors (sqrt(1/4 / n)).
    assert abs(float(np.mean(samples <= median)) - 0.5) < 5 * math.sqrt(0.25 / 400_000)
