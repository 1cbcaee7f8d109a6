"""Exit distribution and exit time against independent references (docs/model.md, section 5).

References: a 60+-digit mpmath dense solve of the same chain (including the near-singular
renewal system of eq. 14 with T -> 0, which float64 cannot solve), a hand-computed D = 2 case,
Monte Carlo, and properties.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

import mpmath
import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray

from models import (
    ExitAnalysis,
    RiskChain,
    StateSpace,
    birth_death_exit_analysis,
    exit_analysis,
    simulate_trips,
)
from models.chain import chain_bands, chain_log_ratios
from models.errors import InvalidParameterError
from models.exit import exit_log_odds_from_zero, exit_probabilities_from_zero, log_ruin_sum

# The contract: every component within 1e-10 relative of the high-precision reference.
RELATIVE = 1e-10


@dataclass(frozen=True)
class Reference:
    """Exit quantities of a birth-death chain solved densely in mpmath."""

    h: list[mpmath.mpf]
    safe: list[mpmath.mpf]
    trip: list[mpmath.mpf]
    trip_accident: list[mpmath.mpf]
    visits: list[mpmath.mpf]
    g: list[mpmath.mpf]  # states 0..D, then T


def mp_reference(up: NDArray[np.float64], down: NDArray[np.float64]) -> Reference:
    """Dense high-precision solve of the chain whose off-diagonal entries are `up`, `down`.

    The floats are taken exactly and each stay probability is 1 - up - down in exact
    arithmetic: the chain the O(D) solver works on (it never forms 1 - P_ii). The precision
    grows with t(0) / h(0), the scale of the renewal system's condition number (trips can be
    1e56 frames long when returning to free driving takes many errors).
    """
    n = up.size
    with mpmath.workdps(60):
        u = [mpmath.mpf(float(x)) for x in up]
        d = [mpmath.mpf(float(x)) for x in down]
        h0 = _mp_solve(u, d, n, rhs=[0] * (n - 1) + [u[-1]])[0]
        t0 = _mp_solve(u, d, n, rhs=[1] * n)[0]
        scale = t0 / h0 if h0 > 0 else t0
    digits = 60 + 2 * max(0, int(mpmath.log10(scale)) + 1)
    with mpmath.workdps(digits):
        u = [mpmath.mpf(float(x)) for x in up]
        d = [mpmath.mpf(float(x)) for x in down]
        h = _mp_solve(u, d, n, rhs=[0] * (n - 1) + [u[-1]])
        safe = _mp_solve(u, d, n, rhs=[d[0]] + [0] * (n - 1))
        trip = _mp_solve(u, d, n, rhs=[1] * n)
        trip_accident = _mp_solve(u, d, n, rhs=h)
        visits = _mp_solve(u, d, n, rhs=[1] + [0] * (n - 1), transpose=True)
        # Eq. 14 with T -> 0: unknowns g(0..D), g(T); g(T) - g(0) = 1.
        matrix = _mp_generator(u, d, size=n + 1)
        matrix[0, n] = -d[0]
        matrix[n, n] = 1
        matrix[n, 0] = -1
        g = list(mpmath.lu_solve(matrix, mpmath.matrix([1] * (n + 1))))
        return Reference(h, safe, trip, trip_accident, visits, g)


def _mp_generator(u: list[mpmath.mpf], d: list[mpmath.mpf], *, size: int) -> mpmath.matrix:
    """I - Q of the transient states 0..n-1 (diagonal: total outflow), in a size x size matrix."""
    n = len(u)
    matrix = mpmath.zeros(size, size)
    for i in range(n):
        matrix[i, i] = u[i] + d[i]
        if i + 1 < n:
            matrix[i, i + 1] = -u[i]
        if i > 0:
            matrix[i, i - 1] = -d[i]
    return matrix


def _mp_solve(
    u: list[mpmath.mpf],
    d: list[mpmath.mpf],
    n: int,
    *,
    rhs: Sequence[object],
    transpose: bool = False,
) -> list[mpmath.mpf]:
    matrix = _mp_generator(u, d, size=n)
    if transpose:
        matrix = matrix.T
    return list(mpmath.lu_solve(matrix, mpmath.matrix(rhs)))


def assert_close(name: str, ours: NDArray[np.float64], reference: list[mpmath.mpf]) -> None:
    for i, (value, exact) in enumerate(zip(ours, reference, strict=True)):
        exact_float = float(exact)
        if exact == 0:
            assert value == 0.0, f"{name}[{i}] = {value!r}, reference 0"
            continue
        error = abs(mpmath.mpf(float(value)) - exact) / abs(exact)
        assert error <= RELATIVE, f"{name}[{i}] = {value!r}, reference {exact_float!r}: {error}"


def check_against_reference(
    analysis: ExitAnalysis, up: NDArray[np.float64], down: NDArray[np.float64]
) -> None:
    ref = mp_reference(up, down)
    n = up.size
    assert_close("h", analysis.exit_probability[:n], ref.h)
    assert_close("safe", analysis.safe_probability[:n], ref.safe)
    assert_close("trip", analysis.expected_trip_frames[:n], ref.trip)
    assert_close("visits", analysis.expected_visits[:n], ref.visits)
    conditional = [ta / hh for ta, hh in zip(ref.trip_accident, ref.h, strict=True)]
    assert_close("trip_given_accident", analysis.expected_accident_trip_frames[:n], conditional)
    assert_close("g", analysis.expected_exit_time_frames[:n], ref.g[:n])
    assert_close("g(T)", analysis.expected_exit_time_frames[n + 1 :], ref.g[n:])


def random_paper_chain(rng: np.random.Generator) -> RiskChain:
    D = int(rng.integers(2, 41))
    c = int(rng.integers(1, D + 1))
    alpha = float(10.0 ** rng.uniform(-6, -0.7))
    beta = float(rng.uniform(0.0, 1.0 - alpha))
    space = StateSpace(
        frame_period_s=1 / 15,
        detect_s=0.8 + 0.2 * D,
        deadline_s=0.8,
        n_intervals=D,
        conflict_state=c,
    )
    return RiskChain.from_parameters(
        space,
        alpha=alpha,
        beta=beta,
        p0=float(rng.uniform(0.01, 0.999)),
        p3=float(10.0 ** rng.uniform(-5, -0.5)),
    )


@pytest.mark.parametrize("seed", range(40))
def test_random_paper_chains_match_high_precision_reference(seed: int) -> None:
    chain = random_paper_chain(np.random.default_rng(seed))
    check_against_reference(exit_analysis(chain), chain.up, chain.down)


@pytest.mark.parametrize("seed", range(20))
def test_random_birth_death_chains_match_high_precision_reference(seed: int) -> None:
    rng = np.random.default_rng(1000 + seed)
    n = int(rng.integers(1, 40))
    # Rates spread over many decades so that h(0) falls far below float64's comfort zone.
    up = 10.0 ** rng.uniform(-4, 0, n) * rng.uniform(0, 0.5, n)
    down = rng.uniform(0, 0.5, n)
    down[0] = 10.0 ** rng.uniform(-6, -0.5)
    check_against_reference(birth_death_exit_analysis(up, down), up, down)


def test_rare_accident_far_below_1e_50_is_exact() -> None:
    space = StateSpace(
        frame_period_s=0.02, detect_s=7.0, deadline_s=0.8, n_intervals=31, conflict_state=2
    )
    chain = RiskChain.from_parameters(space, alpha=1e-4, beta=0.2, p0=0.95, p3=0.01)
    analysis = exit_analysis(chain)
    assert 0.0 < analysis.h0 < 1e-100
    check_against_reference(analysis, chain.up, chain.down)


def test_float64_lapack_is_not_good_enough_here() -> None:
    """Why the solver exists: a dense float64 solve misses the contract on a rare chain."""
    space = StateSpace(
        frame_period_s=0.02, detect_s=7.0, deadline_s=0.8, n_intervals=31, conflict_state=2
    )
    chain = RiskChain.from_parameters(space, alpha=1e-4, beta=0.2, p0=0.95, p3=0.01)
    D = space.n_intervals
    P = chain.transition_matrix()
    g_dense = np.linalg.solve(np.eye(D + 2) - _renewal_block(P, D), np.ones(D + 2))
    ref = mp_reference(chain.up, chain.down)
    dense_error = abs(float(g_dense[0]) - float(ref.g[0])) / float(ref.g[0])
    ours_error = abs(exit_analysis(chain).g0_frames - float(ref.g[0])) / float(ref.g[0])
    assert ours_error <= RELATIVE < dense_error


def _renewal_block(P: NDArray[np.float64], D: int) -> NDArray[np.float64]:
    """Transition block of states 0..D and T with T -> 0 (the crash state dropped)."""
    keep = [*range(D + 1), D + 2]
    block = P[np.ix_(keep, keep)].copy()
    block[-1, :] = 0.0
    block[-1, 0] = 1.0
    return block


def test_hand_computed_d2_case() -> None:
    """D = 2, c = 1, alpha = 1/10, beta = 3/10, p0 = 1/2, p3 = 1/5 (p1 = p2 = 2/5), solved by hand.

    h: h0 = p2 h1 / (p2 + p3) = 2/3 h1; row 1 gives h1 = (h0 + h2) / 2, so h2 = 4/3 h1; row 2
    gives (1 - beta) h2 = (1 - gamma) h1 + alpha, i.e. 14/15 h1 = 9/15 h1 + 1/10: h1 = 3/10.
    t = 1 + Q t: 3/5 t0 = 1 + 2/5 t1, 2/5 t1 = 1 + (t0 + t2)/5, 7/10 t2 = 1 + 3/5 t1, giving
    t = (13, 17, 16). g0 = (t0 + 1 - h0)/h0 = 69, g1 = t1 + (1 - h1)(1 + g0) = 66, g2 = 58,
    g(T) = 70; and eq. 14 at state 0 holds: 1 + 0.4*69 + 0.4*66 + 0.2*70 = 69.
    """
    space = StateSpace(
        frame_period_s=0.1, detect_s=1.0, deadline_s=0.6, n_intervals=2, conflict_state=1
    )
    chain = RiskChain.from_parameters(space, alpha=0.1, beta=0.3, p0=0.5, p3=0.2)
    analysis = exit_analysis(chain)
    expected: list[tuple[str, list[Fraction], NDArray[np.float64]]] = [
        (
            "h",
            [Fraction(1, 5), Fraction(3, 10), Fraction(2, 5), Fraction(1), Fraction(0)],
            analysis.exit_probability,
        ),
        ("t", [Fraction(v) for v in (13, 17, 16, 0, 0)], analysis.expected_trip_frames),
        ("g", [Fraction(v) for v in (69, 66, 58, 0, 70)], analysis.expected_exit_time_frames),
    ]
    for name, values, ours in expected:
        # 1e-13: alpha = 0.1 and beta = 0.3 are not exact binary numbers.
        np.testing.assert_allclose(
            ours, np.array([float(v) for v in values]), rtol=1e-13, err_msg=name
        )
    assert analysis.g0_s == pytest.approx(6.9, rel=1e-13)


@given(
    alpha=st.floats(1e-6, 0.5),
    beta_share=st.floats(0.0, 1.0),
    p0=st.floats(0.0, 1.0),
    p3=st.floats(1e-6, 1.0),
    D=st.integers(1, 30),
    c_share=st.floats(0.0, 1.0),
)
def test_properties_of_h_and_g(
    alpha: float, beta_share: float, p0: float, p3: float, D: int, c_share: float
) -> None:
    c = 1 + min(D - 1, int(c_share * D))
    space = StateSpace(
        frame_period_s=0.05, detect_s=0.5 + 0.1 * D, deadline_s=0.5, n_intervals=D, conflict_state=c
    )
    chain = RiskChain.from_parameters(
        space, alpha=alpha, beta=beta_share * (1 - alpha), p0=p0, p3=p3
    )
    analysis = exit_analysis(chain)
    h = analysis.exit_probability
    assert np.all((h >= 0.0) & (h <= 1.0))
    # A skip-free chain must pass x+1 to reach the crash from x: h is non-decreasing in x.
    assert np.all(np.diff(h[: D + 2]) >= -1e-15 * h[1 : D + 2])
    if analysis.trip_terminates[0]:
        # The two exits are exhaustive; 1e-13 covers the O(D eps) error of two sums.
        np.testing.assert_allclose(h + analysis.safe_probability, 1.0, rtol=1e-13)
    if analysis.h0 > 0.0 and math.isfinite(analysis.expected_trip_frames[0]):
        # Wald's identity over trips, docs/model.md, section 5: g(0) = L/h(0) + 1/h(0) - 1.
        L, h0 = analysis.expected_trip_frames[0], analysis.h0
        assert analysis.g0_frames == pytest.approx(L / h0 + 1 / h0 - 1, rel=1e-8)
        # The occupancy from 0 sums to the expected trip length (row 0 of N times 1).
        assert analysis.expected_visits[: D + 1].sum() == pytest.approx(L, rel=1e-12)


def test_monte_carlo_agrees_with_h_trip_length_and_g() -> None:
    space = StateSpace.from_config(n_intervals=4, detect_s=1.6, conflict_state=2)
    chain = RiskChain.from_parameters(space, alpha=0.15, beta=0.3, p0=0.6, p3=0.05)
    analysis = exit_analysis(chain)
    trips = simulate_trips(chain, 100_000, seed=7)
    crashed = trips.exit_states == space.crash_state
    assert np.all(crashed | (trips.exit_states == space.terminal_state))
    # 4 standard errors: a false alarm once in ~16,000 runs, and the seed is fixed.
    se_h = math.sqrt(analysis.h0 * (1 - analysis.h0) / trips.n_trips)
    assert abs(crashed.mean() - analysis.h0) < 4 * se_h
    lengths = trips.lengths
    se_t = lengths.std() / math.sqrt(lengths.size)
    assert abs(lengths.mean() - analysis.expected_trip_frames[0]) < 4 * se_t
    # g(0): frames until the first crash over a sequence of trips, T -> 0 costing one frame.
    crash_ends = np.flatnonzero(crashed)
    per_trip = lengths + (~crashed)  # a safe trip adds its step T -> 0
    totals = np.add.reduceat(per_trip, np.concatenate(([0], crash_ends[:-1] + 1)))
    se_g = totals.std() / math.sqrt(totals.size)
    assert abs(totals.mean() - analysis.g0_frames) < 4 * se_g


def test_paper_experiment_lower_threshold_is_riskier() -> None:
    """Section 4: alpha = 0.02, beta = 0.34, delta = 1/15 s, sigma = 0.2 s, D = 8.

    The 1.4 s conflict threshold (c = 5) must come out riskier than 2.0 s (c = 2): a higher
    accident probability per trip and a shorter expected time to an accident.
    """
    results = {}
    for threshold in (2.0, 1.4):
        space = StateSpace.from_config(
            frame_period_s=1 / 15, sigma_s=0.2, conflict_threshold_s=threshold
        )
        assert space.n_intervals == 8
        chain = RiskChain.from_parameters(space, alpha=0.02, beta=0.34, p0=0.9, p3=0.01)
        results[threshold] = exit_analysis(chain)
    assert results[1.4].h0 > results[2.0].h0
    assert results[1.4].g0_s < results[2.0].g0_s


def test_unreachable_accident_gives_zero_and_infinite_time() -> None:
    # alpha = 0 with c < D: relaxation rows never move up, so the crash cannot be reached,
    # and state 1 never moves down, so once there a trip never ends either.
    space = StateSpace.from_config()
    chain = RiskChain.from_parameters(space, alpha=0.0, beta=0.3, p0=0.5, p3=0.1)
    analysis = exit_analysis(chain)
    D = space.n_intervals
    assert np.all(analysis.exit_probability[: D + 1] == 0.0)
    assert not np.any(analysis.accident_reachable[: D + 1])
    assert np.all(np.isinf(analysis.expected_exit_time_frames[: D + 1]))
    assert not analysis.trip_terminates[0]
    assert math.isinf(analysis.expected_trip_frames[1])


def test_state_zero_that_never_leaves_cannot_crash() -> None:
    space = StateSpace.from_config()
    chain = RiskChain.from_parameters(space, alpha=0.02, beta=0.34, p0=1.0, p3=0.1)
    analysis = exit_analysis(chain)
    assert analysis.h0 == 0.0
    assert not analysis.accident_reachable[0]
    assert analysis.accident_reachable[1]
    assert analysis.expected_trip_frames[0] == pytest.approx(10.0, rel=1e-14)  # 1 / p3
    assert math.isinf(analysis.g0_frames)


def test_underflow_is_not_mistaken_for_unreachable() -> None:
    space = StateSpace(
        frame_period_s=0.001, detect_s=100.8, deadline_s=0.8, n_intervals=1000, conflict_state=2
    )
    chain = RiskChain.from_parameters(space, alpha=0.02, beta=0.34, p0=0.9, p3=0.01)
    analysis = exit_analysis(chain)
    assert analysis.h0 == 0.0  # far below 1e-308
    assert analysis.accident_reachable[0]
    assert analysis.expected_exit_time_frames[-3] > 0.0  # g(D) is finite and positive
    assert analysis.exit_probability[1000] > 0.0


def test_birth_death_input_is_validated() -> None:
    with pytest.raises(InvalidParameterError) as excinfo:
        birth_death_exit_analysis([0.5, 0.7], [0.2, 0.4])
    assert excinfo.value.field == "down[1]"
    with pytest.raises(InvalidParameterError) as excinfo:
        birth_death_exit_analysis([0.5, -0.1], [0.2, 0.4])
    assert excinfo.value.field == "up[1]"
    with pytest.raises(InvalidParameterError):
        birth_death_exit_analysis([0.5], [0.2, 0.4])


@given(
    alpha=st.floats(1e-6, 0.5),
    beta_share=st.floats(0.0, 1.0),
    p0=st.floats(0.0, 0.999),
    p3=st.floats(1e-4, 1.0),
    D=st.integers(2, 16),
)
def test_a_higher_conflict_threshold_lowers_h0_when_errors_are_rarer_than_intent(
    alpha: float, beta_share: float, p0: float, p3: float, D: int
) -> None:
    """The paper's claim: a higher TTA safety threshold (a lower c) reduces h(0).

    It holds when an error is no likelier than the intended move (alpha <= 1 - gamma); with
    alpha > 1 - gamma the drift of the relaxation rows reverses and it can fail, so the
    property is stated for the regime the paper describes.
    """
    beta = beta_share * (1.0 - 2.0 * alpha)  # alpha <= 1 - alpha - beta, up to rounding
    assume(alpha <= 1.0 - alpha - beta)  # the regime, exactly as the chain's floats see it
    h0 = []
    for c in range(1, D + 1):
        space = StateSpace(
            frame_period_s=0.05,
            detect_s=0.5 + 0.1 * D,
            deadline_s=0.5,
            n_intervals=D,
            conflict_state=c,
        )
        chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
        h0.append(exit_analysis(chain).h0)
    steps = np.diff(h0)
    # 1e-13 relative: each h0 carries an O(D eps) rounding error.
    assert np.all(steps >= -1e-13 * np.asarray(h0[1:]))


#: Zero, or far from the denormals (where the solver's trap test and the closed form part:
#: a state left with probability 5e-324 is a trap in float arithmetic, not in the formula).
_band_value = st.one_of(st.just(0.0), st.floats(1e-6, 0.5))


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 12).flatmap(
        lambda n: st.tuples(
            st.lists(_band_value, min_size=n, max_size=n),
            st.lists(_band_value, min_size=n, max_size=n),
        )
    )
)
def test_h0_of_many_chains_at_once_is_the_solvers(bands: tuple[list[float], list[float]]) -> None:
    """The closed form against the O(D) solver, chain by chain (rows of a batch, and alone)."""
    up, down = np.array(bands[0]), np.array(bands[1])
    expected = birth_death_exit_analysis(up, down).h0
    batch = exit_probabilities_from_zero(np.stack([up, up]), np.stack([down, down]))
    # Both are subtraction-free; 1e-11 relative covers log-sum-exp on terms up to e^700.
    assert batch.shape == (2,)
    assert batch == pytest.approx([expected, expected], rel=1e-11, abs=1e-300)


def test_h0_of_many_chains_from_the_chains_own_bands() -> None:
    space = StateSpace.from_config(n_intervals=10, conflict_state=3)
    alphas = np.array([0.001, 0.05, 0.3])
    betas = np.array([0.002, 0.1, 0.6])
    p0, p3 = 0.9, 0.02  # as from_parameters makes p1 and p2 of them
    up, down, _ = chain_bands(space, alphas, betas, (1 - p3) * p0, (1 - p3) * (1 - p0), p3)
    for i, (alpha, beta) in enumerate(zip(alphas, betas, strict=True)):
        chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=0.9, p3=0.02)
        assert np.array_equal(up[i], chain.up)
        assert np.array_equal(down[i], chain.down)
    assert exit_probabilities_from_zero(up, down) == pytest.approx(
        [
            exit_analysis(RiskChain.from_parameters(space, alpha=a, beta=b, p0=0.9, p3=0.02)).h0
            for a, b in zip(alphas, betas, strict=True)
        ],
        rel=1e-12,
    )


@settings(max_examples=200, deadline=None)
@given(
    st.integers(1, 12).flatmap(
        lambda n: st.tuples(
            st.lists(_band_value, min_size=n, max_size=n),
            st.lists(_band_value, min_size=n, max_size=n),
        )
    )
)
def test_the_log_odds_are_the_solvers(bands: tuple[list[float], list[float]]) -> None:
    """log((1 - h0) / h0) from the closed form against the O(D) solver's safe and exit
    probabilities (each computed directly there): 1e-11 relative on the odds, as above."""
    up, down = np.array(bands[0]), np.array(bands[1])
    analysis = birth_death_exit_analysis(up, down)
    h0, safe0 = analysis.h0, float(analysis.safe_probability[0])
    got = float(exit_log_odds_from_zero(up, down))
    if h0 == 0.0:
        assert got == math.inf
    elif safe0 == 0.0:
        assert got == -math.inf
    else:
        assert math.exp(got) == pytest.approx(safe0 / h0, rel=1e-11)


def test_the_log_odds_factor_through_row_0() -> None:
    """(1 - h0) / h0 = (down_0 / up_0) S with S from rows 1..D (log_ruin_sum of the chain's
    log-ratios): against the solver on the paper's chain and a rare-accident one."""
    space = StateSpace.from_config()
    for alpha, beta, p0, p3 in ((0.15, 0.15, 0.8, 0.1), (0.001, 0.3, 0.95, 0.01)):
        chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
        analysis = exit_analysis(chain)
        log_s = float(log_ruin_sum(chain_log_ratios(space, alpha, beta)))
        row0 = math.log(p3 / ((1 - p3) * (1 - p0)))
        odds = float(analysis.safe_probability[0]) / analysis.h0
        # A few D eps on both sides, times the log-odds' size (up to about 40 here).
        assert row0 + log_s == pytest.approx(math.log(odds), rel=1e-13)


def test_the_ruin_sum_of_many_chains_is_the_same_sum() -> None:
    """Many chains take the state-by-state running sum, few take numpy's cumsum: the same
    partial sums, then numpy's sums of the exponentials, pairwise along a contiguous axis or
    row by row, which part in the last bits (1e-15 absolute in log S is 1e-15 relative in S,
    what h0 sees); against log1p of the plain sum of products too; and +inf (a row never
    left upward) wins."""
    rng = np.random.default_rng(3)
    ratios = rng.normal(0.0, 3.0, size=(2000, 9))
    ratios[5, 4] = np.inf
    ratios[6, 2], ratios[6, 5] = -np.inf, np.inf
    many = log_ruin_sum(ratios)
    few = np.array([log_ruin_sum(row[None, :])[0] for row in ratios])
    np.testing.assert_allclose(many, few, rtol=2e-15, atol=1e-15)
    assert many[5] == many[6] == few[5] == few[6] == np.inf
    expected = np.log1p(np.exp(np.cumsum(ratios[:4], axis=-1)).sum(axis=-1))
    np.testing.assert_allclose(many[:4], expected, rtol=1e-14, atol=1e-15)
    assert log_ruin_sum(np.zeros((3, 0))).tolist() == [0.0, 0.0, 0.0]  # no rows: S = 1
