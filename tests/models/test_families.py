"""The paper and per_state families (docs/model.md, section 14) against independent references.

References: the row likelihoods written out here cell by cell and maximised with
scipy.optimize; a dense solve of the per_state chain's exit equations; simulations of chains
with known per-row parameters; the conjugate update done by hand; the beta-binomial marginal
likelihood of scipy.stats maximised by another optimiser. The shares that BIC and the LR test
give on seeded vehicles are printed as tables (run with -s) for docs/model.md (section 14).
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import optimize, stats

from models import (
    ConfigMismatchError,
    InvalidParameterError,
    PerStateStrength,
    RiskChain,
    StateSpace,
    StrengthFit,
    TransitionCounts,
    chain_bands,
    classify_rows,
    classify_transitions,
    compare_families,
    exit_analysis,
    fit_alpha_beta,
    fit_per_state,
    fit_per_state_strength,
    per_state_bands,
    per_state_exit,
    shrink_per_state,
    simulate_band_trips,
    simulate_trips,
)


def space_with(*, D: int, c: int) -> StateSpace:
    """A state space on the default thresholds with D intervals and conflict state c."""
    return StateSpace.from_config(n_intervals=D, conflict_state=c)


def role(i: int, j: int, c: int) -> str:
    """The role of i -> j (i in 1..D) by docs/model.md, section 6, written here from the table: A
    error, B delay, M move out of c, N intended."""
    if i == c:
        return "N" if j == c else "M"
    if j == i:
        return "B"
    intended_up = i < c
    return "N" if (j > i) == intended_up else "A"


def random_matrix(rng: np.random.Generator, D: int, scale: int = 30) -> NDArray[np.int64]:
    """Counts in every possible cell of rows 0..D (jumps included), none where counting
    cannot put them."""
    matrix = np.zeros((D + 3, D + 3), dtype=np.int64)
    matrix[: D + 1, : D + 2] = rng.integers(0, scale, size=(D + 1, D + 2))
    matrix[0, D + 2] = rng.integers(1, scale)
    return matrix


def matrix_from_rows(
    D: int,
    c: int,
    errors: NDArray[np.int64],
    delays: NDArray[np.int64],
    moves: int,
    intended: NDArray[np.int64],
) -> NDArray[np.int64]:
    """A count matrix with adjacent moves only, from each row's A_i, B_i, N_i and row c's M
    (split between c - 1 and c + 1)."""
    matrix = np.zeros((D + 3, D + 3), dtype=np.int64)
    for i in range(1, D + 1):
        if i == c:
            matrix[i, i] = intended[i - 1]
            matrix[i, i - 1] = moves // 2
            matrix[i, i + 1] = moves - moves // 2
            continue
        step = 1 if i < c else -1
        matrix[i, i + step] = intended[i - 1]
        matrix[i, i] = delays[i - 1]
        matrix[i, i - step] = errors[i - 1]
    return matrix


# --- the classification, per row ------------------------------------------------------------


@pytest.mark.parametrize(("D", "c"), [(5, 3), (5, 1), (5, 5), (1, 1)])
def test_rows_are_classified_by_hand_and_sum_to_the_paper_counts(D: int, c: int) -> None:
    rng = np.random.default_rng(D * 10 + c)
    matrix = random_matrix(rng, D)
    rows = classify_rows(matrix, c)
    for i in range(1, D + 1):
        totals = {"A": 0, "B": 0, "M": 0, "N": 0}
        for j in range(D + 2):
            totals[role(i, j, c)] += int(matrix[i, j])
        assert rows.errors[i - 1] == totals["A"]
        assert rows.delays[i - 1] == totals["B"]
        assert rows.conflict_moves[i - 1] == totals["M"]
        assert rows.intended[i - 1] == totals["N"]
        assert rows.non_adjacent[i - 1] == sum(
            int(matrix[i, j]) for j in range(D + 2) if abs(i - j) > 1
        )
    assert rows.directions() == classify_transitions(matrix, c)


# --- per-row MLE and log-likelihoods --------------------------------------------------------


def row_log_likelihood(
    matrix: NDArray[np.int64], c: int, alpha: NDArray[np.float64], beta: NDArray[np.float64]
) -> float:
    """sum over cells of rows 1..D of count x log(the cell's probability), the cell's
    probability from its role (row c: gamma_c / 2 per move, the 2^-M included)."""
    D = matrix.shape[0] - 3
    total = 0.0
    for i in range(1, D + 1):
        a, b = alpha[i - 1], beta[i - 1]
        g = a + b
        probability = {"A": a, "B": b, "M": g / 2, "N": 1 - g}
        for j in range(D + 2):
            count = int(matrix[i, j])
            if count:
                total += count * math.log(probability[role(i, j, c)])
    return total


def softmax3(u: NDArray[np.float64]) -> tuple[float, float]:
    """(alpha, beta) with (alpha, beta, 1 - gamma) = softmax(u_1, u_2, 0)."""
    weights = np.exp([u[0], u[1], 0.0])
    weights /= weights.sum()
    return float(weights[0]), float(weights[1])


HAND = [
    # (D, c, seed): rows with every role present
    (4, 2, 1),
    (6, 3, 2),
    (5, 1, 3),
    (5, 5, 4),
]


@pytest.mark.parametrize(("D", "c", "seed"), HAND)
def test_per_row_mle_is_the_numerical_maximum_of_each_row(D: int, c: int, seed: int) -> None:
    """Each row's likelihood in (alpha_i, beta_i, 1 - gamma_i) = softmax(u_1, u_2, 0),
    maximised by Nelder-Mead: another parametrisation and optimiser than the closed form."""
    matrix = random_matrix(np.random.default_rng(seed), D) + 1
    matrix[D + 1 :, :] = 0
    matrix[1 : D + 1, D + 2] = 0
    counts = TransitionCounts.from_matrix(space_with(D=D, c=c), matrix)
    estimate = fit_per_state(counts)
    for i in range(1, D + 1):
        row = np.zeros((D + 3, D + 3), dtype=np.int64)
        row[i] = matrix[i]
        if i == c:

            def negative_c(x: NDArray[np.float64], row: NDArray[np.int64] = row) -> float:
                return -row_log_likelihood(row, c, np.full(D, x[0] / 2), np.full(D, x[0] / 2))

            found = optimize.minimize(negative_c, [0.5], bounds=[(1e-9, 1 - 1e-9)])
            # The bounded quasi-Newton search stops at 1e-6 of the maximum of a smooth,
            # strictly concave function of one variable.
            assert estimate.gamma[i - 1] == pytest.approx(found.x[0], abs=1e-5)
            continue

        def negative(u: NDArray[np.float64], row: NDArray[np.int64] = row) -> float:
            a, b = softmax3(u)
            return -row_log_likelihood(row, c, np.full(D, a), np.full(D, b))

        found = optimize.minimize(
            negative,
            [0.0, 0.0],
            method="Nelder-Mead",
            options={"xatol": 1e-10, "fatol": 1e-13, "maxiter": 5000},
        )
        alpha_found, beta_found = softmax3(found.x)
        # Nelder-Mead to 1e-10 in the log-odds of a strictly concave row likelihood.
        assert estimate.alpha[i - 1] == pytest.approx(alpha_found, abs=1e-7)
        assert estimate.beta[i - 1] == pytest.approx(beta_found, abs=1e-7)
    assert estimate.gamma_identified.all()
    assert estimate.theta_identified.sum() == D - 1
    assert estimate.n_parameters == 2 * D - 1


@pytest.mark.parametrize(("D", "c", "seed"), HAND)
def test_log_likelihoods_are_the_sums_over_cells(D: int, c: int, seed: int) -> None:
    matrix = random_matrix(np.random.default_rng(seed + 100), D) + 1
    matrix[D + 1 :, :] = 0
    matrix[1 : D + 1, D + 2] = 0
    counts = TransitionCounts.from_matrix(space_with(D=D, c=c), matrix)
    comparison = compare_families(counts)
    estimate = fit_per_state(counts)
    paper = fit_alpha_beta(classify_transitions(matrix, c))
    shared_alpha = np.full(D, paper.alpha.value)
    shared_beta = np.full(D, paper.beta.value)
    # Sums of a few hundred logarithms: 1e-12 relative is float64 rounding.
    assert comparison.paper.log_likelihood == pytest.approx(
        row_log_likelihood(matrix, c, shared_alpha, shared_beta), rel=1e-12
    )
    assert comparison.per_state.log_likelihood == pytest.approx(
        row_log_likelihood(matrix, c, estimate.alpha, estimate.beta), rel=1e-12
    )
    n = int(matrix[1 : D + 1].sum())
    assert comparison.n_transitions == n
    assert comparison.paper.n_parameters == 2
    assert comparison.per_state.n_parameters == 2 * D - 1
    assert comparison.paper.bic == pytest.approx(
        -2 * comparison.paper.log_likelihood + 2 * math.log(n), rel=1e-12
    )
    assert comparison.per_state.bic == pytest.approx(
        -2 * comparison.per_state.log_likelihood + (2 * D - 1) * math.log(n), rel=1e-12
    )
    statistic = 2 * (comparison.per_state.log_likelihood - comparison.paper.log_likelihood)
    assert comparison.lr_statistic == pytest.approx(statistic, rel=1e-9)
    assert comparison.lr_df == 2 * D - 3
    assert comparison.lr_p_value == pytest.approx(stats.chi2.sf(statistic, 2 * D - 3), rel=1e-9)
    lower = "per_state" if comparison.per_state.bic < comparison.paper.bic else "paper"
    assert comparison.preferred == lower


def test_identified_parameters_count_what_the_data_determine() -> None:
    D, c = 5, 3
    space = space_with(D=D, c=c)
    nothing = compare_families(TransitionCounts.zeros(space))
    assert (nothing.paper.n_parameters, nothing.per_state.n_parameters) == (0, 0)
    assert (nothing.lr_df, nothing.lr_p_value, nothing.preferred) == (0, 1.0, "paper")
    # Only row c: gamma_c, one parameter in either family.
    only_c = np.zeros((D + 3, D + 3), dtype=np.int64)
    only_c[c, c], only_c[c, c + 1] = 20, 4
    comparison = compare_families(TransitionCounts.from_matrix(space, only_c))
    assert (comparison.paper.n_parameters, comparison.per_state.n_parameters) == (1, 1)
    assert comparison.lr_statistic == 0.0
    # Intended moves only in rows 1 and 4 (A + B = 0): gamma_1, gamma_4 against one gamma.
    intended = np.zeros((D + 3, D + 3), dtype=np.int64)
    intended[1, 2], intended[4, 3] = 10, 7
    comparison = compare_families(TransitionCounts.from_matrix(space, intended))
    assert (comparison.paper.n_parameters, comparison.per_state.n_parameters) == (1, 2)
    estimate = fit_per_state(TransitionCounts.from_matrix(space, intended))
    assert estimate.gamma_identified.tolist() == [True, False, False, True, False]
    assert not estimate.theta_identified.any()
    assert np.isnan(estimate.theta).all()


# --- the chain ------------------------------------------------------------------------------


@pytest.mark.parametrize(("D", "c"), [(8, 2), (8, 1), (8, 8), (1, 1), (3, 2)])
def test_the_paper_chain_is_per_state_with_equal_rows(D: int, c: int) -> None:
    space = space_with(D=D, c=c)
    chain = RiskChain.from_parameters(space, alpha=0.07, beta=0.31, p0=0.93, p3=0.02)
    bands = per_state_bands(space, np.full(D, 0.07), np.full(D, 0.31), chain.p1, chain.p2, chain.p3)
    paper_bands = chain_bands(space, 0.07, 0.31, chain.p1, chain.p2, chain.p3)
    for mine, paper in zip(bands, paper_bands, strict=True):
        assert np.array_equal(mine, paper)  # bit for bit: the same arithmetic
    analysis = per_state_exit(
        space, np.full(D, 0.07), np.full(D, 0.31), chain.p1, chain.p2, chain.p3
    )
    assert np.array_equal(analysis.exit_probability, chain_exit(chain))


def chain_exit(chain: RiskChain) -> NDArray[np.float64]:
    return exit_analysis(chain).exit_probability


def test_per_state_bands_follow_the_table_row_by_row() -> None:
    D, c = 5, 3
    alpha = np.array([0.1, 0.2, 0.15, 0.05, 0.3])
    beta = np.array([0.3, 0.1, 0.25, 0.6, 0.2])
    up, down, stay = per_state_bands(space_with(D=D, c=c), alpha, beta, 0.9, 0.08, 0.02)
    gamma = alpha + beta
    assert (up[0], down[0], stay[0]) == (0.08, 0.02, 0.9)
    for i in (1, 2):  # tension
        assert (up[i], down[i], stay[i]) == (1 - gamma[i - 1], alpha[i - 1], beta[i - 1])
    assert (up[3], down[3], stay[3]) == (gamma[2] / 2, gamma[2] / 2, 1 - gamma[2])
    for i in (4, 5):  # relaxation
        assert (up[i], down[i], stay[i]) == (alpha[i - 1], 1 - gamma[i - 1], beta[i - 1])


@pytest.mark.parametrize(
    ("alpha", "beta", "field"),
    [
        ([0.1, 0.1, -0.1, 0.1], [0.1] * 4, "alpha[3]"),
        ([0.1] * 4, [0.1, 1.2, 0.1, 0.1], "beta[2]"),
        ([0.1, 0.1, 0.1, 0.6], [0.1, 0.1, 0.1, 0.5], "beta[4]"),
        ([0.1, math.nan, 0.1, 0.1], [0.1] * 4, "alpha[2]"),
        ([0.1] * 3, [0.1] * 3, "alpha"),
    ],
)
def test_bands_refuse_bad_rows_and_name_them(
    alpha: list[float], beta: list[float], field: str
) -> None:
    with pytest.raises(InvalidParameterError) as raised:
        per_state_bands(space_with(D=4, c=2), alpha, beta, 0.9, 0.09, 0.01)
    assert raised.value.field == field


def test_bands_refuse_a_row_zero_that_does_not_sum_to_one() -> None:
    with pytest.raises(InvalidParameterError, match="p3"):
        per_state_bands(space_with(D=4, c=2), [0.1] * 4, [0.1] * 4, 0.9, 0.09, 0.02)


def test_per_state_exit_is_the_dense_solve() -> None:
    """(I - Q) h = r and (I - Q) t = 1 on 0..D with numpy.linalg.solve: a moderate chain
    (h(0) near 1e-3) on which the dense float64 solve is itself good to ~1e-13."""
    D, c = 12, 5
    rng = np.random.default_rng(7)
    alpha = rng.uniform(0.05, 0.35, size=D)
    beta = rng.uniform(0.05, 0.5, size=D)
    space = space_with(D=D, c=c)
    analysis = per_state_exit(space, alpha, beta, 0.8, 0.15, 0.05)
    up, down, stay = per_state_bands(space, alpha, beta, 0.8, 0.15, 0.05)
    q = np.diag(stay) + np.diag(up[:-1], 1) + np.diag(down[1:], -1)
    crash = np.zeros(D + 1)
    crash[D] = up[D]
    h = np.linalg.solve(np.eye(D + 1) - q, crash)
    t = np.linalg.solve(np.eye(D + 1) - q, np.ones(D + 1))
    assert 1e-6 < h[0] < 1e-1
    # The subtraction-free solver is exact to a few D eps; the dense one to ~cond x eps.
    np.testing.assert_allclose(analysis.exit_probability[: D + 1], h, rtol=1e-10)
    np.testing.assert_allclose(analysis.expected_trip_frames[: D + 1], t, rtol=1e-10)


# --- recovery from a simulation -------------------------------------------------------------

#: A chain whose rows differ and all get visited: D = 5, c = 3.
TRUE_ALPHA = np.array([0.08, 0.2, 0.12, 0.30, 0.25])
TRUE_BETA = np.array([0.40, 0.15, 0.30, 0.20, 0.45])
TRUE_ROW0 = (0.85, 0.13, 0.02)


def test_per_row_mle_recovers_each_rows_parameters() -> None:
    D, c = 5, 3
    space = space_with(D=D, c=c)
    up, down, _ = per_state_bands(space, TRUE_ALPHA, TRUE_BETA, *TRUE_ROW0)
    counts = simulate_band_trips(space, up, down, 20_000, seed=11).counts()
    estimate = fit_per_state(counts)
    rows = estimate.rows
    gamma, theta = TRUE_ALPHA + TRUE_BETA, TRUE_ALPHA / (TRUE_ALPHA + TRUE_BETA)
    for i in range(D):
        n = int(rows.totals[i])
        assert n > 2_000  # every row is visited enough to test
        # 4 binomial standard errors: 13 checks, each missed with probability 6e-5.
        sd = math.sqrt(gamma[i] * (1 - gamma[i]) / n)
        assert abs(estimate.gamma[i] - gamma[i]) < 4 * sd
        if i == c - 1:
            continue
        m = int(rows.errors[i] + rows.delays[i])
        sd = math.sqrt(theta[i] * (1 - theta[i]) / m)
        assert abs(estimate.theta[i] - theta[i]) < 4 * sd
    comparison = compare_families(counts)
    assert comparison.preferred == "per_state"
    assert comparison.lr_p_value < 1e-10


# --- shrinkage ------------------------------------------------------------------------------


def strength(s_g: float, s_t: float) -> PerStateStrength:
    """Strengths set by hand."""
    return PerStateStrength(
        gamma=StrengthFit(s_g, math.nan, 0, 0, capped=False),
        theta=StrengthFit(s_t, math.nan, 0, 0, capped=False),
    )


def test_the_posterior_mean_is_the_conjugate_update_by_hand() -> None:
    D, c = 4, 2
    # Row 1: A 2, B 3, N 5; row 2 (c): M 4, N 6; row 3: nothing; row 4: A 0, B 1, N 9.
    matrix = matrix_from_rows(
        D, c, np.array([2, 0, 0, 0]), np.array([3, 0, 0, 1]), 4, np.array([5, 6, 0, 9])
    )
    counts = TransitionCounts.from_matrix(space_with(D=D, c=c), matrix)
    shrunk = shrink_per_state(counts, centre_gamma=0.3, centre_theta=0.2, strength=strength(10, 4))
    # gamma ~ Beta(3, 7) -> Beta(3 + k, 7 + n - k); theta ~ Beta(0.8, 3.2) -> + (A, B).
    assert shrunk.gamma.tolist() == pytest.approx([8 / 20, 7 / 20, 0.3, 4 / 20], rel=1e-15)
    assert shrunk.theta.tolist() == pytest.approx([2.8 / 9, 0.2, 0.2, 0.8 / 5], rel=1e-15)
    assert shrunk.alpha[0] == pytest.approx(8 / 20 * 2.8 / 9, rel=1e-15)
    # Without strengths: the MLE where identified, the centre elsewhere.
    plain = shrink_per_state(counts, centre_gamma=0.3, centre_theta=0.2, strength=None)
    assert plain.gamma.tolist() == pytest.approx([0.5, 0.4, 0.3, 0.1], rel=1e-15)
    assert plain.theta.tolist() == pytest.approx([0.4, 0.2, 0.2, 0.0], abs=1e-15)
    with pytest.raises(InvalidParameterError, match="centre_theta"):
        shrink_per_state(counts, centre_gamma=0.3, centre_theta=math.nan, strength=None)


@pytest.mark.parametrize("n_trips", [1, 200_000])
def test_shrinkage_follows_the_data_volume(n_trips: int) -> None:
    """Paper chain data: with little of it the shrunk rows stay near the shared estimate
    (nearer than the per-row MLE); with much of it the shrunk rows are the per-row MLE."""
    D, c = 5, 3
    space = space_with(D=D, c=c)
    chain = RiskChain.from_parameters(space, alpha=0.15, beta=0.35, p1=0.85, p2=0.13, p3=0.02)
    counts = simulate_trips(chain, n_trips, seed=5).counts()
    paper = fit_alpha_beta(classify_transitions(counts.matrix, c))
    g, t = paper.gamma.value, paper.alpha.value / paper.gamma.value
    s_g = 200.0
    shrunk = shrink_per_state(counts, centre_gamma=g, centre_theta=t, strength=strength(s_g, 100))
    mle = fit_per_state(counts)
    seen = mle.gamma_identified
    shrunk_distance = float(np.abs(shrunk.gamma[seen] - g).sum())
    mle_distance = float(np.abs(mle.gamma[seen] - g).sum())
    z_max = float(np.max(mle.rows.totals / (mle.rows.totals + s_g)))
    print(
        f"\n{n_trips} trips: sum |gamma_i - g| shrunk {shrunk_distance:.2e}, "
        f"per-row MLE {mle_distance:.2e} (largest Z {z_max:.3f})"
    )
    assert mle_distance > 0
    if n_trips == 1:
        # One trip (a few moves per row) against a prior worth 200 moves: Z < 1/2 in every
        # row, so the shrunk rows are less than half as far from the centre.
        assert z_max < 0.5
        assert shrunk_distance < 0.5 * mle_distance
    else:
        # n_i of 10^5 or more against 200: Z > 0.998, so the rows sit within 0.2% of the
        # MLE's distance from the centre.
        assert z_max > 0.998
        np.testing.assert_allclose(shrunk.gamma, mle.gamma, atol=2e-3 * mle_distance + 1e-12)
        assert np.all(np.abs(shrunk.gamma - mle.gamma) <= np.abs(mle.gamma - g))


# --- which family the data support ----------------------------------------------------------

#: Rows that differ (D = 8, c = 2): the shape the per_state family is for, with beta rising.
PER_ROW_ALPHA = np.array([0.06, 0.10, 0.14, 0.18, 0.12, 0.16, 0.14, 0.18])
PER_ROW_BETA = np.array([0.30, 0.36, 0.40, 0.34, 0.50, 0.42, 0.46, 0.40])
PAPER_ALPHA, PAPER_BETA = 0.14, 0.40
ROW0 = (0.85, 0.13, 0.02)


def vehicle_counts(
    alpha: NDArray[np.float64], beta: NDArray[np.float64], n_trips: int, seed: int
) -> TransitionCounts:
    space = space_with(D=8, c=2)
    up, down, _ = per_state_bands(space, alpha, beta, *ROW0)
    return simulate_band_trips(space, up, down, n_trips, seed=seed).counts()


@pytest.mark.slow
def test_bic_picks_the_family_that_made_the_data() -> None:
    volumes = (1, 2, 5, 10, 20, 100)
    print(
        "\ntrips per vehicle | rows 1..D transitions (median) | paper data: BIC paper | "
        "per-row data: BIC per_state | per-row data: LR p < 0.05"
    )
    shares = {}
    for n_trips in volumes:
        paper_votes, per_state_votes, lr_votes, sizes = 0, 0, 0, []
        for seed in range(100):
            paper = compare_families(
                vehicle_counts(
                    np.full(8, PAPER_ALPHA), np.full(8, PAPER_BETA), n_trips, 1000 + seed
                )
            )
            per_row = compare_families(
                vehicle_counts(PER_ROW_ALPHA, PER_ROW_BETA, n_trips, 5000 + seed)
            )
            paper_votes += paper.preferred == "paper"
            per_state_votes += per_row.preferred == "per_state"
            lr_votes += per_row.lr_p_value < 0.05
            sizes.append(per_row.n_transitions)
        shares[n_trips] = (paper_votes / 100, per_state_votes / 100)
        print(
            f"{n_trips:17d} | {int(np.median(sizes)):30d} | {paper_votes:19d}% | "
            f"{per_state_votes:26d}% | {lr_votes:25d}%"
        )
    # BIC's penalty (2D - 3) ln n / 2 exceeds the LR statistic's chi-square(13) almost
    # always: at n ~ 10^3, ln n ~ 7 and P(chi2(13) > 13 x 7) ~ 1e-13.
    assert all(paper_share >= 0.95 for paper_share, _ in shares.values())
    # With 100 trips (~5 x 10^4 moves) the rows' differences give an LR statistic in the
    # hundreds (2 n x the per-row Kullback-Leibler divergence, ~ 4e-3 per move), far above
    # the penalty of ~ 13 x 11 / 2.
    assert shares[100][1] >= 0.95
    # And BIC's power grows with the data (up to the binomial noise of 100 vehicles, 0.1).
    power = [shares[n][1] for n in volumes]
    assert all(later >= earlier - 0.1 for earlier, later in itertools.pairwise(power))


@pytest.mark.slow
def test_the_lr_test_has_its_level_on_paper_data() -> None:
    """300 paper-chain vehicles with every row well observed: P(p < 0.05) is 0.05 up to the
    binomial's 3 standard errors (0.038), and the statistic's mean is its df (13), to 3
    standard errors of the mean of 300 chi-square(13) draws (3 sqrt(26 / 300) = 0.88)."""
    rejections, statistics_ = 0, []
    for seed in range(300):
        comparison = compare_families(
            vehicle_counts(np.full(8, PAPER_ALPHA), np.full(8, PAPER_BETA), 200, 20_000 + seed)
        )
        assert comparison.lr_df == 2 * 8 - 1 - 2
        rejections += comparison.lr_p_value < 0.05
        statistics_.append(comparison.lr_statistic)
    share = rejections / 300
    mean = float(np.mean(statistics_))
    print(f"\nLR test on 300 paper vehicles: P(p < 0.05) = {share:.3f}, mean statistic {mean:.2f}")
    assert abs(share - 0.05) < 3 * math.sqrt(0.05 * 0.95 / 300)
    assert abs(mean - 13) < 3 * math.sqrt(2 * 13 / 300)


# --- the strength's empirical-Bayes fit -----------------------------------------------------


def simulated_fleet(
    seed: int, vehicles: int, s_g: float, s_t: float, transitions: int, D: int = 8, c: int = 2
) -> list[TransitionCounts]:
    """Vehicles whose rows draw gamma_i ~ Beta(s_g g_v, s_g (1 - g_v)) and theta_i ~
    Beta(s_t t_v, s_t (1 - t_v)) around the vehicle's own (g_v, t_v); counts per row binomial
    on `transitions` to 2 x `transitions` moves."""
    rng = np.random.default_rng(seed)
    space = space_with(D=D, c=c)
    fleet = []
    for _ in range(vehicles):
        g_v, t_v = rng.uniform(0.2, 0.6), rng.uniform(0.1, 0.5)
        gamma = rng.beta(s_g * g_v, s_g * (1 - g_v), size=D)
        theta = rng.beta(s_t * t_v, s_t * (1 - t_v), size=D)
        n = rng.integers(transitions, 2 * transitions, size=D)
        k = rng.binomial(n, gamma)
        errors = rng.binomial(k, theta)
        delays = k - errors
        matrix = matrix_from_rows(
            D,
            c,
            np.where(np.arange(D) == c - 1, 0, errors),
            np.where(np.arange(D) == c - 1, 0, delays),
            int(k[c - 1]),
            n - k,
        )
        fleet.append(TransitionCounts.from_matrix(space, matrix))
    return fleet


def direct_strength(fleet: list[TransitionCounts], part: str) -> float:
    """s maximising scipy's beta-binomial log-pmf over the units, means at each vehicle's
    pooled ratio, by Nelder-Mead in log s from s = 10."""
    k_all, n_all, m_all = [], [], []
    for counts in fleet:
        rows = classify_rows(counts.matrix, counts.space.conflict_state)
        c = counts.space.conflict_state
        if part == "gamma":
            k = rows.errors + rows.delays + rows.conflict_moves
            n = k + rows.intended
        else:
            keep = np.arange(rows.n_rows) != c - 1
            k, n = rows.errors[keep], (rows.errors + rows.delays)[keep]
        k, n = k[n > 0], n[n > 0]
        if k.size >= 2 and 0 < k.sum() < n.sum():
            k_all.append(k)
            n_all.append(n)
            m_all.append(np.full(k.size, k.sum() / n.sum()))
    k, n, m = (np.concatenate(x) for x in (k_all, n_all, m_all))

    def negative(log_s: NDArray[np.float64]) -> float:
        s = math.exp(float(log_s[0]))
        return -float(np.sum(stats.betabinom.logpmf(k, n, s * m, s * (1 - m))))

    found = optimize.minimize(
        negative, [math.log(10.0)], method="Nelder-Mead", options={"xatol": 1e-10, "fatol": 1e-12}
    )
    return math.exp(float(found.x[0]))


def test_the_strength_is_the_maximum_a_direct_search_finds() -> None:
    fleet = simulated_fleet(21, 60, s_g=40.0, s_t=15.0, transitions=80)
    fitted = fit_per_state_strength(fleet)
    for part, fit in (("gamma", fitted.gamma), ("theta", fitted.theta)):
        # Both searches stop at 1e-9 to 1e-10 in log s; the likelihood is flat at the top,
        # so 1e-5 relative in s is what both guarantee.
        assert fit.concentration == pytest.approx(direct_strength(fleet, part), rel=1e-5)
        assert not fit.capped
    assert fitted.gamma.n_units == 60 * 8
    assert fitted.theta.n_units == 60 * 7


def expected_fitted_strength(s: float, trials: float, rows: int) -> float:
    """Where the fit with each mean fixed at its vehicle's pooled MLE lands (moments): the
    spread of a row's proportion about the vehicle's mean is, per m (1 - m), between + noise
    with between = 1 / (s + 1) and noise = s / ((s + 1) n); about the pooled MLE of R rows
    it is (R - 1) / R of that, which the model reads as between' + noise, so
    between' = (R - 1) / R (between + noise) - noise, and the fit lands near 1 / between' - 1."""
    between = 1.0 / (s + 1.0)
    noise = s / ((s + 1.0) * trials)
    shrunk_between = (rows - 1) / rows * (between + noise) - noise
    return 1.0 / shrunk_between - 1.0


@pytest.mark.parametrize(("s_g", "s_t"), [(30.0, 10.0), (300.0, 60.0)])
def test_the_strength_recovers_a_simulated_fleets_concentration(s_g: float, s_t: float) -> None:
    """400 vehicles x 8 rows of 150 to 300 moves (theta: about 40% of them). Fixing each mean
    at the vehicle's pooled MLE biases s upward, by R / (R - 1) when rows differ much more
    than the binomial noise and more when not (`expected_fitted_strength`); the fit must land
    within [0.8, 1.25] of that prediction: the fitted s's sampling spread over 3200 units is
    about 10%, and this allows 2 of it."""
    fleet = simulated_fleet(31, 400, s_g=s_g, s_t=s_t, transitions=150)
    fitted = fit_per_state_strength(fleet)
    gamma_target = expected_fitted_strength(s_g, 225.0, 8)
    theta_target = expected_fitted_strength(s_t, 0.4 * 225.0, 7)
    print(
        f"\ntrue (s_g, s_t) = ({s_g:.0f}, {s_t:.0f}); predicted fit ({gamma_target:.1f}, "
        f"{theta_target:.1f}); fitted ({fitted.gamma.concentration:.1f}, "
        f"{fitted.theta.concentration:.1f})"
    )
    assert 0.8 * gamma_target < fitted.gamma.concentration < 1.25 * gamma_target
    assert 0.8 * theta_target < fitted.theta.concentration < 1.25 * theta_target
    # And the truth itself is within the factor 1.5 the bias reaches here.
    assert s_g <= 1.05 * fitted.gamma.concentration < 1.6 * s_g
    assert s_t <= 1.05 * fitted.theta.concentration < 1.6 * s_t


def test_a_fleet_whose_rows_agree_is_capped_and_says_so() -> None:
    # Rows all share the vehicle's rate: beta-binomial noise only.
    fleet = simulated_fleet(41, 60, s_g=1e9, s_t=1e9, transitions=200)
    fitted = fit_per_state_strength(fleet)
    assert fitted.gamma.capped
    assert fitted.gamma.concentration == pytest.approx(1e6, rel=1e-9)


def test_a_strength_needs_enough_units_and_skips_degenerate_ones() -> None:
    D, c = 4, 2
    space = space_with(D=D, c=c)
    # Never an error: theta's units all have vehicle mean 0 (skipped); gamma's are fine.
    no_errors = matrix_from_rows(
        D, c, np.zeros(D, dtype=np.int64), np.array([3, 0, 4, 5]), 2, np.array([9, 8, 7, 6])
    )
    fleet = [TransitionCounts.from_matrix(space, no_errors)] * 10
    with pytest.raises(InvalidParameterError) as raised:
        fit_per_state_strength(fleet, min_units=20)
    assert raised.value.field == "theta"
    assert "30 skipped" in raised.value.reason
    with pytest.raises(InvalidParameterError) as raised:
        fit_per_state_strength(fleet[:4], min_units=20)
    assert raised.value.field == "gamma"
    # A vehicle with one row of data only says nothing of how rows differ.
    single = np.zeros((D + 3, D + 3), dtype=np.int64)
    single[1, 2], single[1, 1], single[1, 0] = 10, 3, 2
    with pytest.raises(InvalidParameterError, match="1 skipped"):
        fit_per_state_strength([TransitionCounts.from_matrix(space, single)], min_units=1)


# --- invariants -----------------------------------------------------------------------------

row_pairs = st.lists(
    st.tuples(st.floats(0, 1), st.floats(0, 1)).map(lambda ab: (ab[0], ab[1] * (1 - ab[0]))),
    min_size=6,
    max_size=6,
)


@given(row_pairs, st.integers(1, 6), st.floats(0, 1), st.floats(0, 1))
def test_bands_rows_sum_to_one(
    rows: list[tuple[float, float]], c: int, p0: float, p3: float
) -> None:
    alpha, beta = np.array(rows).T
    p1, p2 = (1 - p3) * p0, (1 - p3) * (1 - p0)
    up, down, stay = per_state_bands(space_with(D=6, c=c), alpha, beta, p1, p2, p3)
    np.testing.assert_allclose(up + down + stay, 1.0, rtol=0, atol=1e-12)
    assert np.all((up >= 0) & (down >= 0) & (stay >= 0))


count_matrices = st.integers(0, 2**32 - 1).map(
    lambda seed: random_matrix(np.random.default_rng(seed), 5, scale=8)
)


@given(
    count_matrices,
    st.integers(1, 5),
    st.floats(0.01, 0.99),
    st.floats(0.01, 0.99),
    st.floats(0.1, 1e4),
    st.floats(0.1, 1e4),
)
def test_shrunk_rows_lie_between_the_centre_and_the_mle(
    matrix: NDArray[np.int64], c: int, g: float, t: float, s_g: float, s_t: float
) -> None:
    matrix[1:6, 7] = 0
    counts = TransitionCounts.from_matrix(space_with(D=5, c=c), matrix)
    shrunk = shrink_per_state(counts, centre_gamma=g, centre_theta=t, strength=strength(s_g, s_t))
    mle = fit_per_state(counts)
    for est, centre, fitted, seen in (
        (shrunk.gamma, g, mle.gamma, mle.gamma_identified),
        (shrunk.theta, t, mle.theta, mle.theta_identified),
    ):
        ref = np.where(seen, fitted, centre)
        low, high = np.minimum(ref, centre), np.maximum(ref, centre)
        assert np.all((low - 1e-12 <= est) & (est <= high + 1e-12))


@given(count_matrices, st.integers(1, 5))
def test_per_state_fits_at_least_as_well_as_paper(matrix: NDArray[np.int64], c: int) -> None:
    matrix[1:6, 7] = 0
    comparison = compare_families(TransitionCounts.from_matrix(space_with(D=5, c=c), matrix))
    # Nested families: per_state's maximum is at least paper's, up to rounding of the sums.
    assert comparison.per_state.log_likelihood >= comparison.paper.log_likelihood - 1e-9 * (
        1 + abs(comparison.paper.log_likelihood)
    )
    assert comparison.lr_statistic >= 0.0
    assert 0.0 <= comparison.lr_p_value <= 1.0
    assert comparison.per_state.n_parameters >= comparison.paper.n_parameters


def test_a_strength_is_fitted_under_one_state_space() -> None:
    fleet = simulated_fleet(51, 30, s_g=50.0, s_t=20.0, transitions=50)
    other = TransitionCounts.zeros(space_with(D=8, c=3))
    with pytest.raises(ConfigMismatchError):
        fit_per_state_strength([*fleet, other])
