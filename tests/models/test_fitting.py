"""Maximum-likelihood fit of alpha, beta, p0(k) and p3 (docs/model.md, section 6).

References: count matrices classified by hand, the likelihood L = alpha^A beta^B (gamma/2)^M
(1 - gamma)^N written out here and maximised with scipy.optimize, its Hessian by finite
differences, its profile by numerical maximisation, the grouped binomial likelihood of p0(k)
maximised with scipy, and simulations of chains with known parameters.
"""

from __future__ import annotations

import math
from typing import Any

import mpmath
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import optimize, special, stats

from models import (
    DirectionCounts,
    RiskChain,
    StateSpace,
    StateZeroObservations,
    TransitionCounts,
    classify_transitions,
    fit_alpha_beta,
    fit_p0,
    fit_p3,
    fit_risk_model,
    simulate_trips,
)
from models.errors import InvalidParameterError

#: The chi-square(1) 95% point, computed here rather than taken from models.
CHI2_95 = float(stats.chi2.ppf(0.95, df=1))

Role = str  # "A" error, "B" delay, "M" move out of c, "N" intended


def space_with(*, D: int, c: int) -> StateSpace:
    """A state space on the default thresholds with D intervals and conflict state c."""
    return StateSpace.from_config(n_intervals=D, conflict_state=c)


def matrix_of(D: int, entries: dict[tuple[int, int], int]) -> NDArray[np.int64]:
    """A (D+3) x (D+3) count matrix with the given entries."""
    matrix = np.zeros((D + 3, D + 3), dtype=np.int64)
    for (i, j), count in entries.items():
        matrix[i, j] = count
    return matrix


def expected_directions(labelled: dict[tuple[int, int], tuple[int, Role]]) -> DirectionCounts:
    """Sum hand-assigned roles; a jump of more than one state is non-adjacent."""
    totals = {"A": 0, "B": 0, "M": 0, "N": 0}
    non_adjacent = 0
    for (i, j), (count, role) in labelled.items():
        totals[role] += count
        if abs(i - j) > 1:
            non_adjacent += count
    return DirectionCounts(
        errors=totals["A"],
        delays=totals["B"],
        conflict_moves=totals["M"],
        intended=totals["N"],
        non_adjacent=non_adjacent,
    )


# Rows outside 1..D must be ignored: state 0 (stay, move, trip end) with D = 5, T = 7.
ROW_ZERO = {(0, 0): 100, (0, 1): 20, (0, 7): 5}


def test_classify_interior_conflict_state() -> None:
    D, c = 5, 3  # tension rows 1, 2; conflict row 3; relaxation rows 4, 5
    labelled: dict[tuple[int, int], tuple[int, Role]] = {
        (1, 2): (10, "N"),
        (1, 1): (3, "B"),
        (1, 0): (2, "A"),
        (2, 3): (7, "N"),
        (2, 2): (1, "B"),
        (2, 1): (4, "A"),
        (3, 3): (20, "N"),  # staying in c has probability 1 - gamma
        (3, 2): (5, "M"),
        (3, 4): (6, "M"),
        (4, 3): (8, "N"),
        (4, 4): (2, "B"),
        (4, 5): (3, "A"),
        (5, 4): (9, "N"),
        (5, 5): (1, "B"),
        (5, 6): (2, "A"),  # a crash from D is an error
        # Jumps of more than one state, by direction.
        (1, 3): (1, "N"),
        (2, 0): (1, "A"),
        (3, 5): (1, "M"),
        (5, 3): (1, "N"),
        (4, 6): (1, "A"),
    }
    entries = {key: count for key, (count, _) in labelled.items()} | ROW_ZERO
    got = classify_transitions(matrix_of(D, entries), c)
    expected = expected_directions(labelled)
    assert got == expected
    # Written out: A = 2+4+3+2+1+1, B = 3+1+2+1, M = 5+6+1, N = 10+7+20+8+9+1+1.
    assert (got.errors, got.delays, got.conflict_moves, got.intended) == (13, 7, 12, 56)
    assert got.total == 88
    assert got.non_adjacent == 5
    assert got.non_adjacent_share == pytest.approx(5 / 88, rel=1e-15)  # one division


def test_classify_conflict_state_one() -> None:
    D, c = 5, 1  # no tension rows: row 1 is the conflict row, 2..5 relax
    labelled: dict[tuple[int, int], tuple[int, Role]] = {
        (1, 0): (4, "M"),  # back to free driving is a move out of c
        (1, 1): (11, "N"),
        (1, 2): (6, "M"),
        (2, 1): (9, "N"),
        (2, 2): (3, "B"),
        (2, 3): (2, "A"),
        (3, 2): (5, "N"),
        (3, 4): (1, "A"),
        (5, 6): (1, "A"),  # crash from D
        (5, 5): (2, "B"),
        (4, 1): (1, "N"),  # jump of three, intended direction
    }
    entries = {key: count for key, (count, _) in labelled.items()} | ROW_ZERO
    got = classify_transitions(matrix_of(D, entries), c)
    assert got == expected_directions(labelled)
    assert (got.errors, got.delays, got.conflict_moves, got.intended) == (4, 5, 10, 26)
    assert got.non_adjacent == 1


def test_classify_conflict_state_d() -> None:
    D, c = 5, 5  # rows 1..4 tension, row 5 the conflict row
    labelled: dict[tuple[int, int], tuple[int, Role]] = {
        (1, 0): (3, "A"),  # back to free driving from tension is an error
        (1, 2): (8, "N"),
        (2, 2): (2, "B"),
        (3, 2): (1, "A"),
        (4, 5): (7, "N"),
        (4, 4): (4, "B"),
        (5, 6): (2, "M"),  # crash from c = D: gamma / 2
        (5, 4): (3, "M"),
        (5, 5): (9, "N"),
        (2, 6): (1, "N"),  # jump from tension up into the crash
        (4, 1): (1, "A"),
    }
    entries = {key: count for key, (count, _) in labelled.items()} | ROW_ZERO
    got = classify_transitions(matrix_of(D, entries), c)
    assert got == expected_directions(labelled)
    assert (got.errors, got.delays, got.conflict_moves, got.intended) == (5, 6, 5, 25)
    assert got.non_adjacent == 2


@pytest.mark.parametrize("c", [1, 3, 6])
def test_classification_agrees_with_the_chain(c: int) -> None:
    # Each adjacent transition of rows 1..D must be classified as the chain's eq. 10 entry says.
    D = 6
    alpha, beta = 0.11, 0.23
    gamma = alpha + beta
    chain = RiskChain.from_parameters(space_with(D=D, c=c), alpha=alpha, beta=beta, p0=0.5, p3=0.1)
    matrix = chain.transition_matrix()
    role_probability = {"A": alpha, "B": beta, "M": gamma / 2, "N": 1 - gamma}
    for i in range(1, D + 1):
        for j in (i - 1, i, i + 1):
            got = classify_transitions(matrix_of(D, {(i, j): 1}), c)
            roles = [
                role
                for role, n in zip(
                    "ABMN", (got.errors, got.delays, got.conflict_moves, got.intended), strict=True
                )
                if n == 1
            ]
            assert len(roles) == 1, (i, j)
            assert matrix[i, j] == pytest.approx(role_probability[roles[0]], abs=1e-15), (i, j)


def test_classify_empty_has_nan_share() -> None:
    got = classify_transitions(matrix_of(4, {(0, 0): 3, (0, 6): 1}), 2)
    assert got.total == 0
    assert math.isnan(got.non_adjacent_share)


# --- fit_alpha_beta -------------------------------------------------------------------------


def log_likelihood(counts: tuple[int, int, int, int], alpha: float, beta: float) -> float:
    """log L = A log alpha + B log beta + M log(gamma/2) + N log(1 - gamma), 0 log 0 = 0."""
    A, B, M, N = counts
    gamma = alpha + beta
    if alpha < 0 or beta < 0 or gamma > 1 + 1e-15:  # a + (1 - a) may round above 1
        return -math.inf
    return float(
        special.xlogy(A, alpha)
        + special.xlogy(B, beta)
        + special.xlogy(M, gamma / 2)
        + special.xlogy(N, max(0.0, 1 - gamma))
    )


def directions_of(counts: tuple[int, int, int, int]) -> DirectionCounts:
    A, B, M, N = counts
    return DirectionCounts(errors=A, delays=B, conflict_moves=M, intended=N, non_adjacent=0)


def numerical_mle(counts: tuple[int, int, int, int]) -> tuple[float, float]:
    """argmax of the written-out likelihood by Nelder-Mead inside the simplex."""

    def objective(x: NDArray[np.float64]) -> float:
        value = log_likelihood(counts, float(x[0]), float(x[1]))
        return 1e300 if not math.isfinite(value) else -value

    result = optimize.minimize(
        objective,
        np.array([0.2, 0.2]),
        method="Nelder-Mead",
        options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 20_000},
    )
    return float(result.x[0]), float(result.x[1])


def profile_log_likelihood(counts: tuple[int, int, int, int], value: float, which: str) -> float:
    """max over the other parameter of log L with alpha (or beta) fixed at `value`."""
    room = 1.0 - value

    def objective(partner: float) -> float:
        pair = (value, partner) if which == "alpha" else (partner, value)
        result = log_likelihood(counts, *pair)
        return 1e300 if not math.isfinite(result) else -result

    if room <= 0:
        return -objective(0.0)
    found = optimize.minimize_scalar(
        objective, bounds=(0.0, room), method="bounded", options={"xatol": 1e-14}
    )
    # The bounded search never evaluates the end points themselves; the maximum may sit there.
    return -min(float(found.fun), objective(0.0), objective(room))


INTERIOR = [(30, 70, 50, 350), (5, 1, 3, 40), (12, 3, 9, 2), (200, 40, 15, 2000)]


@pytest.mark.parametrize("counts", INTERIOR)
def test_closed_form_is_the_numerical_maximum(counts: tuple[int, int, int, int]) -> None:
    fit = fit_alpha_beta(directions_of(counts))
    alpha, beta = numerical_mle(counts)
    # Nelder-Mead with xatol 1e-12 on a smooth, strictly concave likelihood: 1e-7 is ample.
    assert fit.alpha.value == pytest.approx(alpha, abs=1e-7)
    assert fit.beta.value == pytest.approx(beta, abs=1e-7)
    assert fit.gamma.value == pytest.approx(alpha + beta, abs=2e-7)
    # And no point the optimiser found is better than the closed form.
    best = log_likelihood(counts, fit.alpha.value, fit.beta.value)
    assert best >= log_likelihood(counts, alpha, beta) - 1e-9


@pytest.mark.parametrize("counts", INTERIOR)
def test_standard_errors_are_the_inverse_observed_information(
    counts: tuple[int, int, int, int],
) -> None:
    fit = fit_alpha_beta(directions_of(counts))
    theta = np.array([fit.alpha.value, fit.beta.value])
    steps = 1e-4 * theta

    def f(x: NDArray[np.float64]) -> float:
        return log_likelihood(counts, float(x[0]), float(x[1]))

    hessian = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            ei = np.eye(2)[i] * steps[i]
            ej = np.eye(2)[j] * steps[j]
            hessian[i, j] = (
                f(theta + ei + ej) - f(theta + ei - ej) - f(theta - ei + ej) + f(theta - ei - ej)
            ) / (4 * steps[i] * steps[j])
    covariance = np.linalg.inv(-hessian)
    # Central differences at relative step 1e-4: truncation ~1e-8, rounding ~1e-9 relative.
    np.testing.assert_allclose(fit.covariance, covariance, rtol=1e-5)
    assert fit.alpha.standard_error == pytest.approx(math.sqrt(covariance[0, 0]), rel=1e-5)
    assert fit.beta.standard_error == pytest.approx(math.sqrt(covariance[1, 1]), rel=1e-5)


PROFILE_CASES = [*INTERIOR, (0, 12, 8, 40), (9, 0, 4, 30), (4, 6, 3, 0), (1, 1, 0, 1)]


@pytest.mark.parametrize("counts", PROFILE_CASES)
def test_intervals_are_profile_likelihood_intervals(counts: tuple[int, int, int, int]) -> None:
    fit = fit_alpha_beta(directions_of(counts))
    best = log_likelihood(counts, fit.alpha.value, fit.beta.value)
    for which, estimate in (("alpha", fit.alpha), ("beta", fit.beta)):
        low, high = estimate.ci95_low, estimate.ci95_high
        assert 0.0 <= low <= estimate.value <= high <= 1.0
        for end, boundary in ((low, 0.0), (high, 1.0)):
            deviance = 2 * (best - profile_log_likelihood(counts, end, which))
            if end == boundary:
                # An interval may only stop at 0 or 1 if the statistic stays below the cut-off.
                assert deviance <= CHI2_95 + 1e-6, (which, end)
            else:
                # Brent to 1e-12 and a bounded scalar search to 1e-14: 1e-6 on the statistic.
                assert deviance == pytest.approx(CHI2_95, abs=1e-6), (which, end)


def test_no_errors_gives_alpha_zero_with_lower_bound_zero() -> None:
    counts = (0, 12, 8, 40)
    fit = fit_alpha_beta(directions_of(counts))
    assert fit.alpha.identifiable
    assert fit.alpha.value == 0.0
    assert fit.alpha.ci95_low == 0.0
    assert fit.alpha.ci95_high > 0.0
    # gamma = (0 + 12 + 8) / 60, all of it delay.
    assert fit.beta.value == pytest.approx(20 / 60, rel=1e-15)  # a few roundings


def test_no_delays_gives_beta_zero_with_lower_bound_zero() -> None:
    fit = fit_alpha_beta(directions_of((9, 0, 4, 30)))
    assert fit.beta.value == 0.0
    assert fit.beta.ci95_low == 0.0
    assert fit.alpha.value == pytest.approx(13 / 43, rel=1e-15)  # a few roundings


def test_no_errors_and_no_delays_is_not_identifiable() -> None:
    fit = fit_alpha_beta(directions_of((0, 0, 6, 30)))
    for estimate in (fit.alpha, fit.beta):
        assert not estimate.identifiable
        assert math.isnan(estimate.value)
        assert math.isnan(estimate.standard_error)
        assert math.isnan(estimate.ci95_low)
        assert math.isnan(estimate.ci95_high)
    assert np.all(np.isnan(fit.covariance))
    # gamma is still determined by the moves out of c against the intended moves.
    assert fit.gamma.identifiable
    assert fit.gamma.value == pytest.approx(6 / 36, rel=1e-15)  # one division


def test_no_data_is_not_identifiable() -> None:
    fit = fit_alpha_beta(directions_of((0, 0, 0, 0)))
    assert not fit.alpha.identifiable
    assert not fit.beta.identifiable
    assert not fit.gamma.identifiable
    assert math.isnan(fit.alpha.value)
    assert math.isnan(fit.gamma.value)


@given(
    counts=st.tuples(
        st.integers(0, 300), st.integers(0, 300), st.integers(0, 300), st.integers(0, 300)
    ).filter(lambda t: t[0] + t[1] > 0),
    alpha=st.floats(0.0, 1.0),
    share=st.floats(0.0, 1.0),
)
def test_closed_form_beats_any_other_point(
    counts: tuple[int, int, int, int], alpha: float, share: float
) -> None:
    fit = fit_alpha_beta(directions_of(counts))
    beta = (1.0 - alpha) * share  # any point of the simplex
    best = log_likelihood(counts, fit.alpha.value, fit.beta.value)
    # Rounding of a sum of at most four terms of size <= 1200 * 40.
    assert best >= log_likelihood(counts, alpha, beta) - 1e-9 * max(1.0, abs(best))
    assert 0.0 <= fit.alpha.ci95_low <= fit.alpha.value <= fit.alpha.ci95_high <= 1.0
    assert 0.0 <= fit.beta.ci95_low <= fit.beta.value <= fit.beta.ci95_high <= 1.0


# --- recovery and coverage by simulation ------------------------------------------------------

TRUE_ALPHA, TRUE_BETA, TRUE_P0, TRUE_P3 = 0.1, 0.2, 0.8, 0.1


def true_chain(space: StateSpace | None = None, *, p0: float = TRUE_P0) -> RiskChain:
    return RiskChain.from_parameters(
        space or StateSpace.from_config(), alpha=TRUE_ALPHA, beta=TRUE_BETA, p0=p0, p3=TRUE_P3
    )


def test_fit_recovers_the_simulated_parameters() -> None:
    counts = simulate_trips(true_chain(), 2000, seed=20240611).counts()
    fit = fit_risk_model(counts)
    assert fit.identifiable
    # 4 standard errors: a false failure has probability ~6e-5 per parameter.
    for estimate, truth in ((fit.alpha, TRUE_ALPHA), (fit.beta, TRUE_BETA), (fit.p3, TRUE_P3)):
        assert abs(estimate.value - truth) < 4 * estimate.standard_error, (estimate, truth)
    assert fit.p0_model is not None
    p0_hat = fit.p0_model.p0()
    se_p0 = fit.p0_model.intercept_se * p0_hat * (1 - p0_hat)  # delta method for expit
    assert abs(p0_hat - TRUE_P0) < 4 * se_p0
    # A simulated birth-death chain never jumps.
    assert fit.non_adjacent_share == 0.0


def test_intervals_cover_the_truth_at_the_nominal_rate() -> None:
    # 200 replicates of 20 trips (about 2500 transitions out of rows 1..D each). If the true
    # coverage is 0.95, the number of covering intervals is Binomial(200, 0.95): mean 190, sd 3.1;
    # P(X <= 181) = 0.6% and P(X >= 198) = 0.2%, so the band 182..197 (91% to 98.5%) fails a
    # correct method with probability under 1% per parameter (the seeds are fixed, so the outcome
    # is reproducible). It rejects 85% intervals (a Wald interval at the wrong quantile, or the
    # standard error alone, ~68%) and over-wide ones (~100%) with certainty in practice.
    chain = true_chain()
    replicates = 200
    covered_alpha = covered_beta = 0
    for seed in range(replicates):
        fit = fit_risk_model(simulate_trips(chain, 20, seed=1000 + seed).counts())
        covered_alpha += fit.alpha.ci95_low <= TRUE_ALPHA <= fit.alpha.ci95_high
        covered_beta += fit.beta.ci95_low <= TRUE_BETA <= fit.beta.ci95_high
    assert 182 <= covered_alpha <= 197, covered_alpha
    assert 182 <= covered_beta <= 197, covered_beta


# --- p0(k) ------------------------------------------------------------------------------------


def observations(table: list[tuple[float, int, int]]) -> StateZeroObservations:
    """State-0 observations from (density, stays, moves) rows."""
    total = StateZeroObservations.empty()
    for density, stays, moves in table:
        total = total + StateZeroObservations.at_density(stays, moves, density)
    return total


def scipy_logistic_fit(table: list[tuple[float, int, int]]) -> NDArray[np.float64]:
    """argmax over (a, b) of sum_k stays log p(k) + moves log(1 - p(k)), logit p = a + b k."""
    k = np.array([row[0] for row in table])
    y1 = np.array([row[1] for row in table], dtype=np.float64)
    y0 = np.array([row[2] for row in table], dtype=np.float64)

    def negative_log_likelihood(theta: NDArray[np.float64]) -> float:
        eta = theta[0] + theta[1] * k
        return -float(np.sum(y1 * special.log_expit(eta) + y0 * special.log_expit(-eta)))

    def gradient(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        p = special.expit(theta[0] + theta[1] * k)
        residual = y1 - (y1 + y0) * p
        return -np.array([residual.sum(), (residual * k).sum()])

    result = optimize.minimize(
        negative_log_likelihood,
        np.zeros(2),
        jac=gradient,
        method="BFGS",
        options={"gtol": 1e-10, "maxiter": 10_000},
    )
    return np.asarray(result.x, dtype=np.float64)


def test_p0_intercept_only_without_density() -> None:
    model = fit_p0(StateZeroObservations.at_density(70, 30, None))
    assert not model.slope_identifiable
    assert model.slope_per_veh_per_km == 0.0
    assert model.intercept == pytest.approx(math.log(70 / 30), rel=1e-14)  # logit of 0.7
    assert model.intercept_se == pytest.approx(math.sqrt(1 / 70 + 1 / 30), rel=1e-14)
    assert math.isnan(model.intercept_slope_cov)  # no slope, no covariance
    assert model.n_observations == 100
    assert model.p0() == pytest.approx(0.7, rel=1e-14)
    assert model.p0(40.0) == pytest.approx(0.7, rel=1e-14)  # no slope: density is ignored


def test_p0_with_densities_matches_scipy() -> None:
    table = [(10.0, 180, 20), (25.0, 300, 100), (40.0, 90, 110), (60.0, 40, 160), (80.5, 5, 45)]
    model = fit_p0(observations(table))
    expected = scipy_logistic_fit(table)
    assert model.slope_identifiable
    # BFGS to a gradient of 1e-10 on a strictly concave likelihood: 1e-6 on the parameters.
    assert model.intercept == pytest.approx(expected[0], abs=1e-6)
    assert model.slope_per_veh_per_km == pytest.approx(expected[1], abs=1e-7)
    # Standard errors: inverse Fisher information X^T W X at the optimum.
    k = np.array([row[0] for row in table])
    n = np.array([row[1] + row[2] for row in table], dtype=np.float64)
    p = special.expit(expected[0] + expected[1] * k)
    design = np.column_stack((np.ones_like(k), k))
    covariance = np.linalg.inv(design.T @ (design * (n * p * (1 - p))[:, None]))
    # Parameters agree to ~1e-6, so the information matrices agree to ~1e-5 relative.
    assert model.intercept_se == pytest.approx(math.sqrt(covariance[0, 0]), rel=1e-4)
    assert model.slope_se == pytest.approx(math.sqrt(covariance[1, 1]), rel=1e-4)
    assert model.intercept_slope_cov == pytest.approx(covariance[0, 1], rel=1e-4)
    assert model.intercept_slope_cov < 0  # a positive mean density: the estimates trade off
    assert model.p0(33.0) == pytest.approx(
        float(special.expit(expected[0] + 33.0 * expected[1])), abs=1e-6
    )


def test_p0_without_a_density_is_taken_at_the_data_mean_density() -> None:
    table = [(10.0, 180, 20), (25.0, 300, 100), (40.0, 90, 110), (60.0, 40, 160), (80.5, 5, 45)]
    model = fit_p0(observations(table))
    trials = [stays + moves for _, stays, moves in table]
    mean_density = sum(k * n for (k, _, _), n in zip(table, trials, strict=True)) / sum(trials)
    # The mean of five grid values: exact up to a few ulps.
    assert model.reference_density_veh_per_km == pytest.approx(mean_density, rel=1e-14)
    assert model.p0() == model.p0(model.reference_density_veh_per_km)
    assert model.p0() != model.p0(0.0)


@pytest.mark.parametrize(
    "table",
    [
        [(10.0, 50, 0), (50.0, 0, 30)],  # complete separation
        [(10.0, 50, 0), (30.0, 20, 20), (50.0, 0, 30)],  # quasi-complete separation
        [(30.0, 60, 40)],  # a single density
    ],
)
def test_p0_falls_back_to_intercept_only(table: list[tuple[float, int, int]]) -> None:
    model = fit_p0(observations(table))
    stays = sum(row[1] for row in table)
    n = sum(row[1] + row[2] for row in table)
    assert not model.slope_identifiable
    assert model.slope_per_veh_per_km == 0.0
    assert model.intercept == pytest.approx(float(special.logit(stays / n)), rel=1e-14)
    assert model.n_observations == n


def test_p0_without_observations_raises() -> None:
    with pytest.raises(InvalidParameterError) as raised:
        fit_p0(StateZeroObservations.empty())
    assert raised.value.field == "p0"


def test_p0_recovers_a_logistic_density_effect() -> None:
    a, b = 2.0, -0.05
    total = TransitionCounts.zeros(StateSpace.from_config())
    for index, density in enumerate((10.0, 25.0, 40.0, 60.0)):
        chain = true_chain(p0=float(special.expit(a + b * density)))
        trips = simulate_trips(chain, 300, seed=77 + index)
        total = total + trips.counts(density_veh_per_km=density)
    model = fit_p0(total.state0)
    assert model.slope_identifiable
    # 4 standard errors: a false failure has probability ~6e-5 per parameter.
    assert abs(model.intercept - a) < 4 * model.intercept_se
    assert abs(model.slope_per_veh_per_km - b) < 4 * model.slope_se
    fit = fit_risk_model(total)
    assert fit.p0_model == model


# --- p3 ---------------------------------------------------------------------------------------


def test_p3_by_hand_with_a_likelihood_ratio_interval() -> None:
    space = space_with(D=4, c=2)
    counts = TransitionCounts.from_matrix(
        space, matrix_of(4, {(0, 0): 80, (0, 1): 15, (0, 6): 5, (1, 0): 15})
    )
    p3 = fit_p3(counts)
    assert p3.identifiable
    assert p3.value == pytest.approx(0.05, rel=1e-15)  # 5 / 100
    assert p3.standard_error == pytest.approx(math.sqrt(0.05 * 0.95 / 100), rel=1e-14)

    def deviance(q: float) -> float:
        best = 5 * math.log(0.05) + 95 * math.log(0.95)
        return 2 * (best - (5 * math.log(q) + 95 * math.log(1 - q))) - CHI2_95

    # Brent to 1e-14 in both: the ends agree far below 1e-9.
    low = optimize.brentq(deviance, 1e-9, 0.05, xtol=1e-14)
    high = optimize.brentq(deviance, 0.05, 0.5, xtol=1e-14)
    assert p3.ci95_low == pytest.approx(low, abs=1e-9)
    assert p3.ci95_high == pytest.approx(high, abs=1e-9)


def test_p3_without_state_zero_data_is_not_identifiable() -> None:
    counts = TransitionCounts.from_matrix(space_with(D=4, c=2), matrix_of(4, {(2, 2): 4}))
    p3 = fit_p3(counts)
    assert not p3.identifiable
    assert math.isnan(p3.value)


# --- fit_risk_model and RiskFit.chain ---------------------------------------------------------


def hand_counts() -> TransitionCounts:
    """D = 4, c = 2: row 0 and rows 1..4 with every role present."""
    entries = {
        (0, 0): 60,
        (0, 1): 30,
        (0, 6): 10,
        (1, 0): 6,
        (1, 1): 10,
        (1, 2): 20,
        (2, 1): 12,
        (2, 2): 40,
        (2, 3): 9,
        (3, 2): 25,
        (3, 3): 8,
        (3, 4): 4,
        (4, 3): 5,
        (4, 4): 2,
        (4, 5): 1,
    }
    return TransitionCounts.from_matrix(space_with(D=4, c=2), matrix_of(4, entries), n_trips=10)


def test_fit_risk_model_by_hand() -> None:
    fit = fit_risk_model(hand_counts())
    # A = 6 + 4 + 1 (1->0, 3->4, 4->5), B = 10 + 8 + 2, M = 12 + 9, N = 20 + 40 + 25 + 5.
    A, B, M, N = 11, 20, 21, 90
    gamma = (A + B + M) / (A + B + M + N)
    assert fit.alpha.value == pytest.approx(gamma * A / (A + B), rel=1e-14)
    assert fit.beta.value == pytest.approx(gamma * B / (A + B), rel=1e-14)
    assert fit.p3.value == pytest.approx(0.1, rel=1e-15)  # 10 / 100
    assert fit.p0_model is not None
    assert fit.p0_model.p0() == pytest.approx(60 / 90, rel=1e-14)  # stays / (stays + moves)
    assert fit.identifiable
    assert fit.unidentifiable_parameters() == []
    assert fit.non_adjacent_share == 0.0


def test_fitted_chain_and_its_overrides() -> None:
    fit = fit_risk_model(hand_counts())
    chain = fit.chain()
    assert chain.alpha == fit.alpha.value
    assert chain.beta == fit.beta.value
    assert chain.p3 == fit.p3.value
    assert chain.p0 == pytest.approx(60 / 90, rel=1e-14)  # p1 / (p1 + p2), a few roundings
    overridden = fit.chain(alpha=0.01)
    assert overridden.alpha == 0.01
    assert overridden.beta == fit.beta.value
    both = fit.chain(alpha=0.02, beta=0.03)
    assert (both.alpha, both.beta) == (0.02, 0.03)
    other = StateSpace.from_config(n_intervals=4, conflict_state=3)
    moved = fit.chain(space=other)
    assert moved.space == other
    matrix = moved.transition_matrix()
    gamma = fit.alpha.value + fit.beta.value
    # Row 3 is now the conflict row: gamma/2 either way, 1 - gamma to stay.
    assert matrix[3, 2] == pytest.approx(gamma / 2, rel=1e-15)
    assert matrix[3, 4] == pytest.approx(gamma / 2, rel=1e-15)
    assert matrix[3, 3] == pytest.approx(1 - gamma, rel=1e-15)
    with pytest.raises(InvalidParameterError):
        fit.chain(alpha=0.9, beta=0.2)  # gamma > 1


def test_fitted_chain_at_a_density() -> None:
    space = StateSpace.from_config()
    total = TransitionCounts.zeros(space)
    for index, (density, p0) in enumerate(((15.0, 0.9), (45.0, 0.6))):
        trips = simulate_trips(true_chain(p0=p0), 100, seed=5 + index)
        total = total + trips.counts(density_veh_per_km=density)
    fit = fit_risk_model(total)
    assert fit.p0_model is not None
    assert fit.p0_model.slope_identifiable
    a, b = fit.p0_model.intercept, fit.p0_model.slope_per_veh_per_km
    chain = fit.chain(density_veh_per_km=30.0)
    # p0 = p1 / (p1 + p2) after the chain's (1 - p3) scaling: a few roundings.
    assert chain.p0 == pytest.approx(float(special.expit(a + 30.0 * b)), rel=1e-12)


def test_chain_of_an_unidentifiable_fit_raises() -> None:
    space = space_with(D=4, c=2)
    only_row_zero = TransitionCounts.from_matrix(space, matrix_of(4, {(0, 0): 9, (0, 6): 1}))
    fit = fit_risk_model(only_row_zero)
    assert not fit.identifiable
    assert fit.unidentifiable_parameters() == ["alpha", "beta"]
    with pytest.raises(InvalidParameterError) as raised:
        fit.chain()
    assert raised.value.field == "alpha"
    # A what-if with both alpha and beta given needs no fitted alpha and beta.
    assert fit.chain(alpha=0.1, beta=0.2).alpha == 0.1

    empty = fit_risk_model(TransitionCounts.zeros(space))
    assert empty.p0_model is None
    assert empty.unidentifiable_parameters() == ["alpha", "beta", "p0", "p3"]
    with pytest.raises(InvalidParameterError):
        empty.chain(alpha=0.1, beta=0.2)


# ---------------------------------------------------------------------------------------------
# Counts near 2^53: the intervals against a 60-digit reference
#
# The likelihood-ratio statistic is a sum of terms o (u - log(1 + u)) >= 0 (`_deviance_term`),
# not the difference of two log-likelihoods of 1e16 (which had lost every digit: NaN, or no
# sign change for the root-finder, and a 500). The reference takes that difference in mpmath
# at 60 digits, where it is exact to 40. Tolerance: the statistic keeps about 8 digits near
# the cut-off (the float spacing of n q against sqrt(n)), so each end lies within 1e-6 of its
# distance from the estimate, plus the root-finder's absolute tolerance, 1e-15 (which also
# covers an end within a few float spacings of 1).
# ---------------------------------------------------------------------------------------------

BIG = 2**53
BIG_COUNTS = [
    (BIG, BIG, 1000, 1),
    (5, 7, BIG, BIG // 2),
    (BIG - 1, 3, BIG, BIG),
    (1000, BIG, 17, BIG),
    (BIG, 1, 0, 0),
    (0, 5, BIG, 5),
]


def _mp_root(function: Any, low: Any, high: Any) -> float:
    """Bisection at 60 digits (the statistic is monotone on each side of the estimate)."""
    rising = function(high) > 0
    for _ in range(400):
        middle = (low + high) / 2
        if (function(middle) > 0) == rising:
            high = middle
        else:
            low = middle
    return float((low + high) / 2)


def _mp_gamma_interval(successes: int, failures: int) -> tuple[float, float]:
    with mpmath.workdps(60):
        n = mpmath.mpf(successes + failures)
        s, f = mpmath.mpf(successes), mpmath.mpf(failures)
        p = s / n

        def log_l(q: Any) -> Any:
            return (s * mpmath.log(q) if s else 0) + (f * mpmath.log(1 - q) if f else 0)

        best = log_l(p)

        def statistic(q: Any) -> Any:
            return 2 * (best - log_l(q)) - CHI2_95

        tiny = mpmath.mpf(10) ** -50
        low = 0.0 if successes == 0 else _mp_root(statistic, tiny, p)
        high = 1.0 if failures == 0 else _mp_root(statistic, p, 1 - tiny)
        return low, high


def _mp_profile_interval(
    counts: tuple[int, int, int, int], *, of_alpha: bool
) -> tuple[float, float]:
    A, B, M, N = (mpmath.mpf(k) for k in counts)
    k_self, k_partner = (A, B) if of_alpha else (B, A)
    with mpmath.workdps(60):

        def profile(x: Any) -> Any:
            # argmax over y of k_partner log y + M log(x + y) + N log(1 - x - y): the quadratic
            # (k+M+N) y^2 - b y - k x (1 - x) = 0 of `_profile_partner`, solved at 60 digits.
            K = k_partner + M + N
            b = k_partner * (1 - 2 * x) + M * (1 - x) - N * x
            y = (b + mpmath.sqrt(b * b + 4 * K * k_partner * x * (1 - x))) / (2 * K)
            terms = [(k_self, x), (k_partner, y), (M, x + y), (N, 1 - x - y)]
            return sum(k * mpmath.log(v) for k, v in terms if k)

        n = A + B + M + N
        estimate = (A + B + M) / n * k_self / (A + B)
        best = profile(estimate)

        def statistic(x: Any) -> Any:
            return 2 * (best - profile(x)) - CHI2_95

        tiny = mpmath.mpf(10) ** -50
        low = 0.0 if k_self == 0 else _mp_root(statistic, tiny, estimate)
        high = _mp_root(statistic, estimate, 1 - tiny) if k_partner + N > 0 else 1.0
        return low, high


@pytest.mark.parametrize("counts", BIG_COUNTS)
def test_intervals_near_2_53_match_a_60_digit_reference(counts: tuple[int, int, int, int]) -> None:
    A, B, M, N = counts
    fit = fit_alpha_beta(directions_of(counts))
    references = {
        "gamma": _mp_gamma_interval(A + B + M, N),
        "alpha": _mp_profile_interval(counts, of_alpha=True),
        "beta": _mp_profile_interval(counts, of_alpha=False),
    }
    for name, (low, high) in references.items():
        estimate = getattr(fit, name)
        for ours, reference in ((estimate.ci95_low, low), (estimate.ci95_high, high)):
            distance = abs(reference - estimate.value)
            assert ours == pytest.approx(reference, abs=1e-6 * distance + 1e-15), (name, counts)
