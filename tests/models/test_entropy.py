"""Risk entropy H(TTA) = E[TTA] and the Shannon entropy of the occupancy (docs/model.md, section 7).

References: a dense float64 computation of the occupancy (row 0 of the fundamental matrix from
numpy.linalg.solve, plus h(0) for the crash) with the state values written out here, a hand
count of a small matrix, and Monte Carlo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from numpy.typing import NDArray

from models import (
    RiskChain,
    StateSpace,
    TransitionCounts,
    empirical_risk_entropy,
    exit_analysis,
    model_risk_entropy,
    occupancy_entropy,
    simulate_trips,
)
from models.errors import InvalidParameterError


def state_values_s(space: StateSpace) -> NDArray[np.float64]:
    """docs/model.md, section 7: -detect for state 0, interval midpoints for 1..D, -deadline / 2 for
    D+1."""
    detect, deadline, D = space.detect_s, space.deadline_s, space.n_intervals
    sigma = (detect - deadline) / D
    midpoints = [-detect + (i - 0.5) * sigma for i in range(1, D + 1)]
    return np.array([-detect, *midpoints, -deadline / 2])


def shannon_bits(pi: NDArray[np.float64]) -> float:
    positive = pi[pi > 0]
    return float(-np.sum(positive * np.log2(positive)))


def dense_occupancy(chain: RiskChain) -> NDArray[np.float64]:
    """Expected visits per trip from 0 to 0..D, then h(0), normalised; dense solves."""
    D = chain.space.n_intervals
    P = chain.transition_matrix()
    Q = P[: D + 1, : D + 1]
    e0 = np.zeros(D + 1)
    e0[0] = 1.0
    visits = np.linalg.solve((np.eye(D + 1) - Q).T, e0)  # row 0 of (I - Q)^-1
    h0 = float(visits @ P[: D + 1, D + 1])  # h(0) = e0^T N r, r the one-step crash column
    weights = np.append(visits, h0)
    normalised: NDArray[np.float64] = weights / weights.sum()
    return normalised


CHAINS = [
    (StateSpace.from_config(), 0.1, 0.2, 0.8, 0.1),
    (StateSpace.from_config(conflict_state=1), 0.05, 0.3, 0.95, 0.02),
    (StateSpace.from_config(conflict_state=8), 0.2, 0.1, 0.5, 0.3),
    (StateSpace.from_config(n_intervals=4, conflict_state=3), 0.3, 0.3, 0.6, 0.05),
    (StateSpace.from_config(detect_s=3.0, deadline_s=1.0, n_intervals=10), 0.02, 0.4, 0.9, 0.01),
]


@pytest.mark.parametrize(("space", "alpha", "beta", "p0", "p3"), CHAINS)
def test_model_entropy_matches_a_dense_computation(
    space: StateSpace, alpha: float, beta: float, p0: float, p3: float
) -> None:
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    got = model_risk_entropy(space, exit_analysis(chain))
    pi = dense_occupancy(chain)
    # A dense LU solve of a well-conditioned (D+1)-system: ~1e-13 relative; 1e-10 leaves room.
    np.testing.assert_allclose(got.occupancy, pi, rtol=1e-10, atol=1e-300)
    assert got.risk_entropy_s == pytest.approx(float(pi @ state_values_s(space)), rel=1e-10)
    assert got.shannon_entropy_bits == pytest.approx(shannon_bits(pi), rel=1e-10)
    assert math.fsum(got.occupancy) == pytest.approx(1.0, abs=1e-14)  # a normalised sum
    assert -space.detect_s <= got.risk_entropy_s <= -space.deadline_s / 2


@given(
    alpha=st.floats(0.01, 0.5),
    beta=st.floats(0.0, 0.49),
    p0=st.floats(0.0, 0.99),
    p3=st.floats(0.01, 1.0),
    c=st.integers(1, 6),
)
def test_model_entropy_matches_dense_for_random_chains(
    alpha: float, beta: float, p0: float, p3: float, c: int
) -> None:
    space = StateSpace.from_config(n_intervals=6, conflict_state=c)
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    got = model_risk_entropy(space, exit_analysis(chain))
    pi = dense_occupancy(chain)
    # With alpha >= 0.01 and D = 6, cond(I - Q) stays below ~1e8: 1e-7 relative is safe for
    # the dense reference (the module's elimination itself is accurate to a few ulps).
    np.testing.assert_allclose(got.occupancy, pi, rtol=1e-7, atol=1e-15)
    assert got.risk_entropy_s == pytest.approx(float(pi @ state_values_s(space)), rel=1e-7)
    assert got.shannon_entropy_bits == pytest.approx(shannon_bits(pi), rel=1e-7, abs=1e-12)


def test_state_values_of_the_default_space() -> None:
    # Written out for detect 2.4, deadline 0.8, sigma 0.2: the values E[TTA] weighs.
    space = StateSpace.from_config()
    expected = [-2.4, -2.3, -2.1, -1.9, -1.7, -1.5, -1.3, -1.1, -0.9, -0.4]
    np.testing.assert_allclose(space.tta_values_s, expected, rtol=1e-14)  # decimal edges


def test_empirical_entropy_by_hand() -> None:
    # D = 2 (sigma 0.8), c = 1: states 0, 1, 2, crash 3, terminal 4.
    space = StateSpace.from_config(n_intervals=2, conflict_state=1)
    matrix = np.zeros((5, 5), dtype=np.int64)
    matrix[0, 0], matrix[0, 1], matrix[0, 4] = 10, 4, 2  # 16 visits of 0 (trip ends included)
    matrix[1, 0], matrix[1, 1], matrix[1, 2] = 3, 2, 3  # 8 visits of 1
    matrix[2, 1], matrix[2, 2], matrix[2, 3] = 2, 1, 1  # 4 visits of 2, one crash
    got = empirical_risk_entropy(TransitionCounts.from_matrix(space, matrix))
    pi = np.array([16, 8, 4, 1]) / 29
    np.testing.assert_allclose(got.occupancy, pi, rtol=1e-15)  # one division each
    # Values: -2.4; midpoints -2.0 and -1.2 of (-2.4, -1.6] and (-1.6, -0.8]; -0.4 for the crash.
    expected_tta = (16 * -2.4 + 8 * -2.0 + 4 * -1.2 + 1 * -0.4) / 29
    assert got.risk_entropy_s == pytest.approx(expected_tta, rel=1e-14)  # a few roundings
    expected_bits = -sum(n / 29 * math.log2(n / 29) for n in (16, 8, 4, 1))
    assert got.shannon_entropy_bits == pytest.approx(expected_bits, rel=1e-14)


def test_empirical_entropy_of_no_data_raises() -> None:
    with pytest.raises(InvalidParameterError) as raised:
        empirical_risk_entropy(TransitionCounts.zeros(StateSpace.from_config()))
    assert raised.value.field == "occupancy"


@pytest.mark.parametrize(
    ("space", "alpha", "beta", "p0", "p3"),
    [
        (StateSpace.from_config(n_intervals=4, conflict_state=3), 0.3, 0.3, 0.6, 0.05),
        (StateSpace.from_config(), 0.15, 0.2, 0.8, 0.1),
    ],
)
def test_model_and_empirical_entropy_agree_on_simulated_data(
    space: StateSpace, alpha: float, beta: float, p0: float, p3: float
) -> None:
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    model = model_risk_entropy(space, exit_analysis(chain))
    batches = [simulate_trips(chain, 250, seed=300 + b).counts() for b in range(40)]
    per_batch = [empirical_risk_entropy(counts) for counts in batches]
    total = batches[0]
    for counts in batches[1:]:
        total = total + counts
    pooled = empirical_risk_entropy(total)
    # 40 independent batches: the pooled figure's Monte Carlo sd is the batch sd / sqrt(40);
    # 4.5 of those (plus float slack) fails a correct model with probability ~1e-5 per figure.
    for name in ("risk_entropy_s", "shannon_entropy_bits"):
        values = np.array([getattr(e, name) for e in per_batch])
        tolerance = 4.5 * values.std(ddof=1) / math.sqrt(len(values)) + 1e-12
        assert abs(getattr(pooled, name) - getattr(model, name)) < tolerance, name
    occupancy = np.array([e.occupancy for e in per_batch])
    tolerance_pi = 4.5 * occupancy.std(axis=0, ddof=1) / math.sqrt(len(per_batch)) + 1e-12
    assert np.all(np.abs(pooled.occupancy - model.occupancy) < tolerance_pi)


@pytest.mark.parametrize("c", [2, 4, 7])
def test_a_chain_that_traps_trips_raises(c: int) -> None:
    # alpha = 0 with 1 < c < D: tension rows never step back to 0, relaxation rows never step
    # up to the crash, so a trip that leaves state 0 never ends.
    space = StateSpace.from_config(conflict_state=c)
    chain = RiskChain.from_parameters(space, alpha=0.0, beta=0.3, p0=0.8, p3=0.1)
    with pytest.raises(InvalidParameterError) as raised:
        model_risk_entropy(space, exit_analysis(chain))
    assert raised.value.field == "expected_visits"


@pytest.mark.parametrize("c", [1, 8])
def test_alpha_zero_at_the_edges_still_terminates(c: int) -> None:
    # c = 1: row 1 steps back to 0 with gamma / 2 and nothing reaches the crash.
    # c = D: nothing steps back to 0, but row D enters the crash with gamma / 2.
    space = StateSpace.from_config(conflict_state=c)
    chain = RiskChain.from_parameters(space, alpha=0.0, beta=0.3, p0=0.8, p3=0.1)
    got = model_risk_entropy(space, exit_analysis(chain))
    pi = dense_occupancy(chain)
    np.testing.assert_allclose(got.occupancy, pi, rtol=1e-10, atol=1e-15)  # as above
    crash = got.occupancy[space.crash_state]
    if c == 1:
        assert crash == 0.0
    else:
        assert crash > 0.0


def test_occupancy_entropy_validates_its_weights() -> None:
    space = StateSpace.from_config(n_intervals=2, conflict_state=1)
    for weights in ([1.0, 2.0, 3.0], [1.0, -1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0]):
        with pytest.raises(InvalidParameterError) as raised:
            occupancy_entropy(space, np.array(weights))
        assert raised.value.field == "occupancy"
    point = occupancy_entropy(space, np.array([0.0, 5.0, 0.0, 0.0]))
    assert point.shannon_entropy_bits == 0.0
    assert point.risk_entropy_s == pytest.approx(-2.0, rel=1e-15)  # midpoint of (-2.4, -1.6]
