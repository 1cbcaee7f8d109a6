"""Goodness of fit of the paper's chain and the drift test (docs/model.md, section 13).

References: hand-merged cells of hand-built matrices with the MLE, G, X^2, df and p-value
written out here in plain Python (scipy.stats.chi2.sf, scipy.stats.power_divergence per row), a
bootstrap written as a loop over replicates, scipy.stats.chi2_contingency row by row for the
homogeneity test, and Monte Carlo fleets of known chains (the level and power checks).

Fleets are drawn row by row (multinomial given each row's total), which is the distribution
the test conditions on, and fast; the drift checks simulate whole trips with `simulate_trips`
because they need trips in order.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy import stats

from models import (
    GoodnessOfFit,
    RiskChain,
    StateSpace,
    TransitionCounts,
    birth_death_exit_analysis,
    classify_transitions,
    direction_cells,
    fit_alpha_beta,
    gamma_share_mle,
    goodness_of_fit,
    homogeneity_test,
    simulate_trips,
    split_halves,
)
from models.errors import InvalidParameterError

Cells = tuple[int, int, int]  # (down, stay, up)
#: Role of the (down, stay, up) cells by kind of row: T tension, C conflict, R relaxation.
ROLES = {"T": ("A", "B", "N"), "C": ("M", "N", "M"), "R": ("N", "B", "A")}
# Rows outside 1..D do not enter: state 0 (stay, move, trip end) with D = 5, T = 7.
ROW_ZERO = {(0, 0): 60, (0, 1): 25, (0, 7): 6}


def space_with(*, D: int, c: int) -> StateSpace:
    """A state space on the default thresholds with D intervals and conflict state c."""
    return StateSpace.from_config(n_intervals=D, conflict_state=c)


def counts_of(space: StateSpace, entries: dict[tuple[int, int], int]) -> TransitionCounts:
    """Counts with the given matrix entries."""
    n = space.n_states
    matrix = np.zeros((n, n), dtype=np.int64)
    for (i, j), count in entries.items():
        matrix[i, j] = count
    return TransitionCounts.from_matrix(space, matrix)


def kinds_of(D: int, c: int) -> dict[int, str]:
    """T, C or R for rows 1..D."""
    return {i: "T" if i < c else "C" if i == c else "R" for i in range(1, D + 1)}


@dataclass(frozen=True)
class Reference:
    """The test written out by hand."""

    alpha: float
    beta: float
    expected: dict[int, tuple[float, float, float]]
    g: float
    x2: float
    df: int
    small_share: float


def reference(cells: dict[int, Cells], kinds: dict[int, str]) -> Reference:
    """MLE, expected cells, G, X^2, df and the share of E < 5, in plain Python."""
    role_totals = {"A": 0, "B": 0, "M": 0, "N": 0}
    for row, observed in cells.items():
        for role, count in zip(ROLES[kinds[row]], observed, strict=True):
            role_totals[role] += count
    A, B, M, N = (role_totals[key] for key in "ABMN")
    gamma = (A + B + M) / (A + B + M + N)
    if A + B > 0:
        alpha, beta, n_parameters = gamma * A / (A + B), gamma * B / (A + B), 2
    else:
        alpha = beta = gamma / 2
        n_parameters = 1
    probability = {"A": alpha, "B": beta, "M": gamma / 2, "N": 1 - gamma}
    expected: dict[int, tuple[float, float, float]] = {}
    g = x2 = 0.0
    small = cells_with_data = rows_with_data = 0
    for row, observed in cells.items():
        n = sum(observed)
        e = tuple(n * probability[role] for role in ROLES[kinds[row]])
        expected[row] = (e[0], e[1], e[2])
        if n == 0:
            continue
        rows_with_data += 1
        for o, e_cell in zip(observed, e, strict=True):
            cells_with_data += 1
            small += e_cell < 5
            if o > 0:
                g += 2 * o * math.log(o / e_cell)
            if e_cell > 0:
                x2 += (o - e_cell) ** 2 / e_cell
    return Reference(
        alpha=alpha,
        beta=beta,
        expected=expected,
        g=g,
        x2=x2,
        df=2 * rows_with_data - n_parameters,
        small_share=small / cells_with_data,
    )


def loop_bootstrap_p(
    cells: dict[int, Cells], kinds: dict[int, str], g_observed: float, *, n: int, seed: int
) -> float:
    """The parametric bootstrap p-value, one replicate and one row at a time."""
    fitted = reference(cells, kinds)
    rng = np.random.default_rng(seed)
    rows = [row for row, observed in cells.items() if sum(observed) > 0]
    probabilities = {row: np.array(fitted.expected[row]) / sum(cells[row]) for row in rows}
    exceed = 0
    for _ in range(n):
        replicate: dict[int, Cells] = {}
        for row in rows:
            draw = rng.multinomial(sum(cells[row]), probabilities[row])
            replicate[row] = (int(draw[0]), int(draw[1]), int(draw[2]))
        exceed += reference(replicate, kinds).g >= g_observed - 1e-9
    return (1 + exceed) / (n + 1)


# The four hand-built cases, on D = 5 with c = 2 (row 1 tension, 2 conflict, 3..5 relaxation):
# each gives its matrix entries and the cells merged by hand.
JUMP = (
    {
        (1, 0): 3, (1, 1): 5, (1, 2): 20, (1, 3): 4,  # (1, 3) is a jump up: intended
        (2, 1): 6, (2, 2): 30, (2, 3): 7, (2, 0): 1,  # (2, 0) jumps down: a move out of c
        (3, 2): 25, (3, 3): 8, (3, 4): 2, (3, 1): 2,  # (3, 1) jumps down: intended
        (4, 3): 10, (4, 4): 3, (4, 5): 1, (4, 6): 1,  # (4, 6) jumps to the crash: an error
        (5, 4): 4, (5, 5): 2, (5, 6): 1,
    },
    {1: (3, 5, 24), 2: (7, 30, 7), 3: (27, 8, 2), 4: (10, 3, 2), 5: (4, 2, 1)},
)  # fmt: skip
EMPTY_ROW = (
    {
        (1, 0): 4, (1, 1): 9, (1, 2): 30,
        (2, 1): 8, (2, 2): 40, (2, 3): 9,
        (3, 2): 30, (3, 3): 10, (3, 5): 3,  # row 4 is never visited: (3, 5) jumps over it
        (5, 4): 2, (5, 5): 1,  # (5, 4) leads into row 4 but the data end there
    },
    {1: (4, 9, 30), 2: (8, 40, 9), 3: (30, 10, 3), 4: (0, 0, 0), 5: (2, 1, 0)},
)  # fmt: skip
ONLY_CONFLICT = (
    {(2, 1): 4, (2, 2): 40, (2, 3): 6},
    {1: (0, 0, 0), 2: (4, 40, 6), 3: (0, 0, 0), 4: (0, 0, 0), 5: (0, 0, 0)},
)
NO_ERRORS = (  # A = 0, so alpha = 0 and the error cells have E = 0 (and O = 0)
    {
        (1, 1): 5, (1, 2): 20,
        (2, 1): 3, (2, 2): 30, (2, 3): 4,
        (3, 2): 20, (3, 3): 6,
        (4, 3): 8, (4, 4): 2,
    },
    {1: (0, 5, 20), 2: (3, 30, 4), 3: (20, 6, 0), 4: (8, 2, 0), 5: (0, 0, 0)},
)  # fmt: skip
CASES = {"jump": JUMP, "empty row": EMPTY_ROW, "only c": ONLY_CONFLICT, "alpha = 0": NO_ERRORS}
#: Whether each case, at scale 1 or 30, has more than 20% of its expected cells below 5.
BOOTSTRAPPED = {
    ("jump", 1): True,
    ("jump", 30): False,
    ("empty row", 1): True,
    ("empty row", 30): False,
    ("only c", 1): False,
    ("only c", 30): False,
    ("alpha = 0", 1): True,  # 6 of 12 cells below 5, 4 of them E = 0
    ("alpha = 0", 30): True,  # 3 of 12: the E = 0 error cells of rows 1, 3 and 4
}


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("scale", [1, 30])
def test_matches_hand_computation(name: str, scale: int) -> None:
    entries, cells = CASES[name]
    entries = {key: scale * count for key, count in entries.items()} | ROW_ZERO
    cells = {row: (scale * o[0], scale * o[1], scale * o[2]) for row, o in cells.items()}
    space = space_with(D=5, c=2)
    counts = counts_of(space, entries)
    kinds = kinds_of(5, 2)
    ref = reference(cells, kinds)
    result = goodness_of_fit(counts, seed=7)

    assert direction_cells(counts.matrix).tolist() == [list(cells[i]) for i in range(1, 6)]
    # A few sums and logs each: agreement to 1e-12 relative, as far as rounding goes.
    assert result.g_statistic == pytest.approx(ref.g, rel=1e-12, abs=1e-12)
    assert result.pearson_x2 == pytest.approx(ref.x2, rel=1e-12, abs=1e-12)
    assert result.df == ref.df
    assert result.alpha == pytest.approx(ref.alpha, rel=1e-14, abs=0)
    assert result.beta == pytest.approx(ref.beta, rel=1e-14, abs=0)
    assert result.small_expected_share == pytest.approx(ref.small_share, rel=1e-15)
    for row in result.rows:
        assert row.observed == cells[row.row]
        assert row.expected == pytest.approx(ref.expected[row.row], rel=1e-13, abs=1e-13)
        e = np.array(ref.expected[row.row])
        o = np.array(cells[row.row])
        pearson = np.divide(o - e, np.sqrt(e), out=np.zeros(3), where=e > 0)
        assert row.residuals == pytest.approx(tuple(pearson), rel=1e-12, abs=1e-12)
        if sum(row.observed) and (e > 0).all():  # scipy's G of one row, where it applies
            scipy_g = stats.power_divergence(o, e, lambda_="log-likelihood").statistic
            assert row.g_contribution == pytest.approx(scipy_g, rel=1e-10, abs=1e-12)

    # Which path each case takes, by hand: more than 20% of E below 5 (the structural zeros
    # of "alpha = 0" count) sends it to the bootstrap.
    bootstrapped = BOOTSTRAPPED[name, scale]
    assert (ref.small_share > 0.2) == bootstrapped
    if bootstrapped:
        assert result.p_value_method == "bootstrap"
        assert result.n_bootstrap == 999
        # Against a loop bootstrap with other random numbers: both estimate one p; the
        # difference of two means of 4000 Bernoullis has sd <= sqrt(2 * 0.25 / 4000) = 0.011,
        # and 4.5 sd leaves a false alarm below 1e-5.
        ours = goodness_of_fit(counts, seed=11, n_bootstrap=4000).p_value
        theirs = loop_bootstrap_p(cells, kinds, ref.g, n=4000, seed=12)
        sd = math.sqrt(2 * max(theirs * (1 - theirs), 1 / 4000) / 4000)
        assert abs(ours - theirs) < 4.5 * sd
    else:
        assert result.p_value_method == "chi_square"
        assert result.n_bootstrap == 0
        assert result.p_value == pytest.approx(stats.chi2.sf(ref.g, ref.df), rel=1e-12)


def test_only_conflict_row_written_out() -> None:
    # gamma = 10 / 50, alpha = beta = gamma / 2: E = (5, 40, 5); one parameter, df = 2 - 1.
    counts = counts_of(space_with(D=5, c=2), ONLY_CONFLICT[0] | ROW_ZERO)
    result = goodness_of_fit(counts, seed=1)
    g = 2 * (4 * math.log(4 / 5) + 6 * math.log(6 / 5))
    assert result.g_statistic == pytest.approx(g, rel=1e-13)
    assert result.pearson_x2 == pytest.approx((1 + 1) / 5, rel=1e-13)
    assert (result.df, result.n_parameters) == (1, 1)
    assert result.p_value == pytest.approx(stats.chi2.sf(g, 1), rel=1e-12)


def test_zero_fitted_cells_stay_zero_in_bootstrap() -> None:
    # alpha = 0: every replicate keeps A* = 0, and G stays finite.
    counts = counts_of(space_with(D=5, c=2), NO_ERRORS[0] | ROW_ZERO)
    result = goodness_of_fit(counts, seed=3)
    assert result.alpha == 0.0
    assert all(math.isfinite(row.g_contribution) for row in result.rows)
    error_cells = [result.rows[0].expected[0]] + [row.expected[2] for row in result.rows[2:]]
    assert error_cells == [0.0] * 4
    assert 0.0 < result.p_value <= 1.0


def test_no_data_and_zero_df_are_undefined() -> None:
    space = space_with(D=5, c=2)
    empty = goodness_of_fit(counts_of(space, ROW_ZERO), seed=1)
    assert (empty.p_value_method, empty.df, empty.n_parameters) == ("none", 0, 0)
    assert math.isnan(empty.p_value)
    assert empty.undefined_reason is not None
    assert empty.worst_rows() == ()
    # One tension row: two parameters fit its three cells exactly.
    one_row = goodness_of_fit(counts_of(space, {(1, 0): 2, (1, 1): 3, (1, 2): 9}), seed=1)
    assert (one_row.p_value_method, one_row.df) == ("none", 0)
    assert one_row.g_statistic == pytest.approx(0.0, abs=1e-12)
    assert math.isnan(one_row.p_value)


def test_worst_rows_rank_by_contribution_to_g() -> None:
    counts = counts_of(space_with(D=5, c=2), JUMP[0] | ROW_ZERO)
    result = goodness_of_fit(counts, seed=1)
    contributions = sorted((row.g_contribution for row in result.rows), reverse=True)
    assert [row.g_contribution for row in result.worst_rows(3)] == contributions[:3]
    assert sum(row.g_contribution for row in result.rows) == pytest.approx(
        result.g_statistic, rel=1e-13
    )
    assert len(result.worst_rows(10)) == 5


def test_seed_reproduces_the_bootstrap() -> None:
    counts = counts_of(space_with(D=5, c=2), JUMP[0] | ROW_ZERO)
    first = goodness_of_fit(counts, seed=np.random.SeedSequence(5))
    assert first == goodness_of_fit(counts, seed=np.random.SeedSequence(5))
    assert first.p_value_method == "bootstrap"


def test_rejects_bad_arguments() -> None:
    counts = counts_of(space_with(D=5, c=2), JUMP[0])
    with pytest.raises(InvalidParameterError, match="n_bootstrap"):
        goodness_of_fit(counts, seed=1, n_bootstrap=0)
    bad = np.zeros((8, 8), dtype=np.int64)
    bad[2, 7] = 1
    with pytest.raises(InvalidParameterError, match=r"transition_counts\[2\]\[7\]"):
        direction_cells(bad)
    with pytest.raises(InvalidParameterError, match="older"):
        homogeneity_test(np.zeros((3, 3), dtype=np.int64), np.zeros((3, 3), dtype=np.int64))
    with pytest.raises(InvalidParameterError, match="trip_matrices"):
        split_halves([])
    with pytest.raises(InvalidParameterError, match="one shape"):
        split_halves([np.zeros((5, 5), dtype=np.int64), np.zeros((6, 6), dtype=np.int64)])


# Monte Carlo: fleets drawn row by row from a chain on D = 8, c = 2.
D8, C8 = 8, 2


def paper_rows(alpha: float, beta: float) -> NDArray[np.float64]:
    """8 x 3 (down, stay, up) probabilities of the paper's chain, c = 2."""
    gamma = alpha + beta
    rows = np.empty((D8, 3))
    rows[0] = (alpha, beta, 1 - gamma)
    rows[1] = (gamma / 2, 1 - gamma, gamma / 2)
    rows[2:] = (1 - gamma, beta, alpha)
    return rows


def fleet_counts(space: StateSpace, cells: NDArray[np.int64]) -> TransitionCounts:
    """Counts whose rows 1..D hold `cells` (D x 3) as adjacent moves."""
    n = space.n_states
    matrix = np.zeros((n, n), dtype=np.int64)
    rows = np.arange(1, D8 + 1)
    matrix[rows, rows - 1] = cells[:, 0]
    matrix[rows, rows] = cells[:, 1]
    matrix[rows, rows + 1] = cells[:, 2]
    matrix[0, 0], matrix[0, 1] = 50, int(cells[0, 0])  # arbitrary, outside rows 1..D
    return TransitionCounts.from_matrix(space, matrix)


def draw_fleets(
    probabilities: NDArray[np.float64], totals: NDArray[np.int64], n: int, seed: int
) -> NDArray[np.int64]:
    """n fleets x D x 3, each row multinomial given its total."""
    rng = np.random.default_rng(seed)
    return rng.multinomial(totals, probabilities, size=(n, D8))


def test_chi_square_p_values_are_uniform() -> None:
    space = space_with(D=D8, c=C8)
    fleets = draw_fleets(paper_rows(0.1, 0.3), np.full(D8, 300), 600, seed=20260611)
    results = [goodness_of_fit(fleet_counts(space, cells), seed=0) for cells in fleets]
    assert {result.p_value_method for result in results} == {"chi_square"}  # E >= 30
    p_values = np.array([result.p_value for result in results])
    ks = stats.kstest(p_values, "uniform")
    print(f"\nKS of 600 chi-square p-values against U(0, 1): p = {ks.pvalue:.3f}")
    # A correct test fails this one run in a thousand; a df off by one gives p far below.
    assert ks.pvalue > 1e-3


def test_chi_square_p_values_are_uniform_on_simulated_trips() -> None:
    # Whole trips of the chain (not rows drawn given their totals): the row totals are random
    # and the trips' dependence is the chain's own. D = 4 so that every row is visited enough
    # for the chi-square path in all 500 fleets.
    space = space_with(D=4, c=2)
    chain = RiskChain.from_parameters(space, alpha=0.25, beta=0.3, p0=0.5, p3=0.05)
    results = [
        goodness_of_fit(simulate_trips(chain, 60, seed=seed).counts(), seed=seed)
        for seed in range(500)
    ]
    assert {result.p_value_method for result in results} == {"chi_square"}
    ks = stats.kstest([result.p_value for result in results], "uniform")
    print(
        f"\nKS of 500 chi-square p-values of simulated trips against U(0, 1): p = {ks.pvalue:.3f}"
    )
    assert ks.pvalue > 1e-3  # as above


#: Sparse rows: errors expected 1.5 times in row 1, < 1 beyond: the bootstrap path.
SPARSE_TOTALS = np.array([15, 25, 10, 6, 4, 2, 1, 1])


def test_bootstrap_holds_its_level_on_sparse_rows() -> None:
    space = space_with(D=D8, c=C8)
    fleets = draw_fleets(paper_rows(0.1, 0.3), SPARSE_TOTALS, 400, seed=20260612)
    results = [
        goodness_of_fit(fleet_counts(space, cells), seed=int(k)) for k, cells in enumerate(fleets)
    ]
    assert {result.p_value_method for result in results} == {"bootstrap"}
    share = float(np.mean([result.p_value < 0.05 for result in results]))
    print(f"\nbootstrap rejections at 5% over 400 sparse fleets: {share:.4f}")
    # Binomial sd of a share of 400 at 0.05 is 0.0109; 3.5 sd (false alarm 5e-4) = 0.038.
    assert abs(share - 0.05) < 0.038


#: A driver whose rows do not share two parameters: rows 1 and 2 are the paper's with
#: alpha = 0.1, beta = 0.3, but in relaxation (rows 3..8) the driver delays more and more,
#: beta_i = 0.3 + 0.07 (1 + (i - 3) / 2), at the expense of the intended move.
HETEROGENEOUS_ROWS = np.array(
    [
        (0.1, 0.3, 0.6),
        (0.2, 0.6, 0.2),
        *[(0.6 - 0.07 * (1 + k / 2), 0.3 + 0.07 * (1 + k / 2), 0.1) for k in range(6)],
    ]
)


def heterogeneous_shares() -> NDArray[np.float64]:
    """Expected visits to rows 1..8 per trip of the heterogeneous chain, normalised."""
    up = np.concatenate(([0.95 * 0.3], HETEROGENEOUS_ROWS[:, 2]))
    down = np.concatenate(([0.05], HETEROGENEOUS_ROWS[:, 0]))
    visits = birth_death_exit_analysis(up, down).expected_visits[1 : D8 + 1]
    shares: NDArray[np.float64] = visits / visits.sum()
    return shares


@pytest.mark.slow
def test_power_grows_with_data() -> None:
    space = space_with(D=D8, c=C8)
    rng = np.random.default_rng(20260613)
    shares = heterogeneous_shares()
    n_vehicles = 200
    sizes = (200, 1000, 5000)
    power: list[float] = []
    methods: list[str] = []
    for size in sizes:
        rejected, bootstrapped = 0, 0
        for k in range(n_vehicles):
            totals = rng.multinomial(size, shares)
            cells = rng.multinomial(totals, HETEROGENEOUS_ROWS)
            result = goodness_of_fit(fleet_counts(space, cells), seed=k)
            rejected += result.p_value < 0.05
            bootstrapped += result.p_value_method == "bootstrap"
        power.append(rejected / n_vehicles)
        methods.append(f"{bootstrapped / n_vehicles:.0%} bootstrap")
    print("\npower of the G-test at 5% (200 vehicles per size)")
    print(f"{'transitions in rows 1..D':>26} {'power':>7}  p-value")
    for size, value, method in zip(sizes, power, methods, strict=True):
        print(f"{size:>26} {value:>7.3f}  {method}")
    # Monotone up to noise: a power estimate of 200 has sd <= 0.035; two sd between sizes.
    assert all(b >= a - 0.07 for a, b in itertools.pairwise(power))
    assert power[-1] > 0.9
    assert power[-1] > power[0] + 0.3


def trip_matrices(chain: RiskChain, n_trips: int, seed: int) -> NDArray[np.int64]:
    """n_trips x (D+3) x (D+3) count matrices of simulated trips, in order."""
    trips = simulate_trips(chain, n_trips, seed=seed)
    n = chain.space.n_states
    states = trips.states
    trip_of = np.repeat(np.arange(n_trips), np.diff(trips.offsets))
    starts = np.ones(states.size, dtype=np.bool_)
    starts[trips.offsets[1:] - 1] = False  # a trip's last state starts no transition
    source = np.flatnonzero(starts)
    flat = trip_of[source] * n * n + states[source] * n + states[source + 1]
    return np.bincount(flat, minlength=n_trips * n * n).reshape(n_trips, n, n)


def drift_p_values(alpha_after: float, n_vehicles: int, trips_per_half: int) -> NDArray[np.float64]:
    """p-values of the drift test of vehicles whose alpha goes 0.05 -> alpha_after halfway."""
    space = StateSpace.from_config()
    before = RiskChain.from_parameters(space, alpha=0.05, beta=0.3, p3=0.05, p0=0.7)
    after = RiskChain.from_parameters(space, alpha=alpha_after, beta=0.3, p3=0.05, p0=0.7)
    p_values = np.empty(n_vehicles)
    for k in range(n_vehicles):
        trips = np.concatenate(
            (
                trip_matrices(before, trips_per_half, seed=2 * k),
                trip_matrices(after, trips_per_half, seed=2 * k + 1),
            )
        )
        halves = split_halves(trips)
        p_values[k] = homogeneity_test(halves.older, halves.newer).p_value
    return p_values


#: Trips per half in the drift checks: about 17,000 transitions in rows 1..D per vehicle (a
#: trip of this chain spends some 720 steps there, circling the conflict state).
DRIFT_TRIPS = 12


def test_drift_detects_alpha_doubling() -> None:
    p_values = drift_p_values(0.10, 100, DRIFT_TRIPS)
    power = float(np.mean(p_values < 0.05))
    trips = 2 * DRIFT_TRIPS
    print(f"\ndrift power at 5%, alpha 0.05 -> 0.10 after {DRIFT_TRIPS} of {trips} trips: {power}")
    assert power > 0.8


def test_drift_holds_its_level_without_change() -> None:
    p_values = drift_p_values(0.05, 400, DRIFT_TRIPS)
    share = float(np.mean(p_values < 0.05))
    print(f"\ndrift rejections at 5% without change, 400 vehicles: {share:.4f}")
    # Binomial sd of a share of 400 at 0.05 is 0.0109; 3.5 sd (false alarm 5e-4) = 0.038.
    assert abs(share - 0.05) < 0.038


def test_homogeneity_matches_chi2_contingency_row_by_row() -> None:
    space = space_with(D=5, c=2)
    older = counts_of(space, JUMP[0] | ROW_ZERO).matrix
    newer = counts_of(space, EMPTY_ROW[0] | ROW_ZERO).matrix
    result = homogeneity_test(older, newer)
    g = 0.0
    df = 0
    for row in range(1, 6):
        table = np.array([JUMP[1][row], EMPTY_ROW[1][row]])
        if not (table.sum(axis=1) > 0).all():
            continue  # row 4: data in the older half only
        table = table[:, table.sum(axis=0) > 0]  # chi2_contingency refuses empty columns
        contingency = stats.chi2_contingency(table, correction=False, lambda_="log-likelihood")
        g += contingency.statistic
        df += contingency.dof
        assert result.row_g_statistics[row - 1] == pytest.approx(
            contingency.statistic, rel=1e-12, abs=1e-12
        )
    assert result.rows_compared == (1, 2, 3, 5)
    assert result.rows_in_one_half == (4,)
    assert result.g_statistic == pytest.approx(g, rel=1e-12)
    assert result.df == df
    assert result.p_value == pytest.approx(stats.chi2.sf(g, df), rel=1e-12)


def test_split_halves_cuts_where_half_is_reached() -> None:
    D = 2
    n = D + 3

    def trip(transitions: int) -> NDArray[np.int64]:
        matrix = np.zeros((n, n), dtype=np.int64)
        matrix[0, 0] = 9  # state 0 does not count toward the halves
        matrix[1, 1] = transitions
        return matrix

    trips = [trip(t) for t in (3, 2, 4, 1, 6)]  # running sums 3, 5, 9, 10, 16: half is 8
    halves = split_halves(trips)
    assert (halves.n_older_trips, halves.n_newer_trips) == (3, 2)
    assert halves.older[1, 1] == 9
    assert halves.newer[1, 1] == 7
    assert halves.older[0, 0] == 27
    same = split_halves(np.stack(trips))
    assert np.array_equal(same.older, halves.older)
    assert np.array_equal(same.newer, halves.newer)
    exactly_half = split_halves([trip(t) for t in (2, 2, 4)])  # 2, 4: reaches 4 of 8
    assert exactly_half.n_older_trips == 2
    nothing = split_halves([trip(0), trip(0)])
    assert (nothing.n_older_trips, nothing.n_newer_trips) == (2, 0)


# Properties on random count matrices.


@st.composite
def count_matrices(draw: st.DrawFn) -> tuple[StateSpace, NDArray[np.int64]]:
    """A state space (D in 1..6) and a valid count matrix under it, sparse or not."""
    D = draw(st.integers(1, 6))
    c = draw(st.integers(1, D))
    high = draw(st.sampled_from([1, 5, 60]))
    n = D + 3
    values = draw(st.lists(st.integers(0, high), min_size=D * (D + 2), max_size=D * (D + 2)))
    matrix = np.zeros((n, n), dtype=np.int64)
    matrix[1 : D + 1, : D + 2] = np.array(values).reshape(D, D + 2)
    matrix[0, 0], matrix[0, 1], matrix[0, n - 1] = 5, 3, 1
    return space_with(D=D, c=c), matrix


@given(count_matrices())
def test_invariants(case: tuple[StateSpace, NDArray[np.int64]]) -> None:
    space, matrix = case
    counts = TransitionCounts.from_matrix(space, matrix)
    result = goodness_of_fit(counts, seed=0, n_bootstrap=99)
    assert result.g_statistic >= 0.0
    assert result.pearson_x2 >= 0.0
    for row in result.rows:  # expected row sums are the observed ones
        assert sum(row.expected) == pytest.approx(row.n_transitions, rel=1e-12, abs=1e-12)
    assert isinstance(result, GoodnessOfFit)
    if result.p_value_method == "none":
        assert math.isnan(result.p_value)
    else:
        assert 0.0 < result.p_value <= 1.0
        assert result.df >= 1
    if result.p_value_method == "bootstrap":
        assert result.p_value >= 1 / 100
    # The cells' roles add up to classify_transitions' counts (jumps merged by direction).
    directions = classify_transitions(matrix, space.conflict_state)
    cells = direction_cells(matrix)
    c = space.conflict_state
    errors = cells[: c - 1, 0].sum() + cells[c:, 2].sum()
    delays = cells[: c - 1, 1].sum() + cells[c:, 1].sum()
    moves = cells[c - 1, 0] + cells[c - 1, 2]
    assert (errors, delays, moves) == (
        directions.errors,
        directions.delays,
        directions.conflict_moves,
    )
    assert cells.sum() == directions.total


@given(count_matrices(), st.integers(1, 5))
def test_homogeneity_invariants(case: tuple[StateSpace, NDArray[np.int64]], k: int) -> None:
    _, matrix = case
    scaled = homogeneity_test(matrix, k * matrix)  # same proportions in every row: no drift
    assert scaled.g_statistic == pytest.approx(0.0, abs=1e-9)
    assert scaled.pearson_x2 == pytest.approx(0.0, abs=1e-9)
    cells = direction_cells(matrix)
    with_data = cells.sum(axis=1) > 0
    assert scaled.df == int(((cells[with_data] > 0).sum(axis=1) - 1).sum())
    other = np.roll(matrix, 1, axis=1)
    other[1:, -1] = 0  # keep the terminal column empty in rows 1..D
    forward, backward = homogeneity_test(matrix, other), homogeneity_test(other, matrix)
    assert forward.g_statistic == pytest.approx(backward.g_statistic, rel=1e-12, abs=1e-12)
    assert forward.df == backward.df
    assert forward.g_statistic >= 0.0


@given(st.integers(0, 50), st.integers(0, 50), st.integers(0, 50), st.integers(0, 50))
def test_vectorised_mle_is_fit_alpha_beta(A: int, B: int, M: int, N: int) -> None:
    from models import DirectionCounts

    fit = fit_alpha_beta(DirectionCounts(A, B, M, N, 0))
    gamma, w = gamma_share_mle(A, B, M, N)
    if A + B + M + N == 0:
        assert np.isnan(gamma)
        return
    assert float(gamma) == fit.gamma.value
    if A + B:
        assert float(gamma * w) == pytest.approx(fit.alpha.value, rel=1e-15, abs=0)
    else:
        assert np.isnan(w)
