"""The transition matrix of eq. 10-11 and its validation (docs/model.md, section 4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from models import RiskChain, StateSpace, validate_transition_matrix
from models.chain import chain_bands, chain_log_ratios
from models.errors import InvalidParameterError


def space_with(D: int, c: int) -> StateSpace:
    return StateSpace(
        frame_period_s=0.05, detect_s=0.5 + 0.1 * D, deadline_s=0.5, n_intervals=D, conflict_state=c
    )


@pytest.mark.parametrize(("D", "c"), [(8, 2), (8, 1), (8, 8), (1, 1), (5, 3)])
def test_matrix_rows_follow_eq_11(D: int, c: int) -> None:
    alpha, beta, p0, p3 = 0.02, 0.34, 0.7, 0.05
    gamma = alpha + beta
    P = RiskChain.from_parameters(
        space_with(D, c), alpha=alpha, beta=beta, p0=p0, p3=p3
    ).transition_matrix()
    T = D + 2
    expected = np.zeros((D + 3, D + 3))
    expected[0, 0], expected[0, 1], expected[0, T] = (1 - p3) * p0, (1 - p3) * (1 - p0), p3
    for i in range(1, c):
        expected[i, i - 1], expected[i, i], expected[i, i + 1] = alpha, beta, 1 - gamma
    expected[c, c - 1], expected[c, c], expected[c, c + 1] = gamma / 2, 1 - gamma, gamma / 2
    for i in range(c + 1, D + 1):
        expected[i, i - 1], expected[i, i], expected[i, i + 1] = 1 - gamma, beta, alpha
    expected[D + 1, D + 1] = expected[T, T] = 1.0
    np.testing.assert_array_equal(P, expected)


def test_p1_p2_may_be_given_directly() -> None:
    chain = RiskChain.from_parameters(space_with(4, 2), alpha=0.1, beta=0.2, p1=0.5, p2=0.3, p3=0.2)
    assert chain.p0 == pytest.approx(0.625, rel=1e-15)
    assert chain.gamma == pytest.approx(0.3, rel=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"alpha": -0.1, "beta": 0.2, "p0": 0.5, "p3": 0.1}, "alpha"),
        ({"alpha": 0.1, "beta": 1.2, "p0": 0.5, "p3": 0.1}, "beta"),
        ({"alpha": 0.6, "beta": 0.5, "p0": 0.5, "p3": 0.1}, "beta"),
        ({"alpha": float("nan"), "beta": 0.5, "p0": 0.5, "p3": 0.1}, "alpha"),
        ({"alpha": 0.1, "beta": 0.2, "p0": 1.5, "p3": 0.1}, "p0"),
        ({"alpha": 0.1, "beta": 0.2, "p0": 0.5, "p3": 1.1}, "p3"),
        ({"alpha": 0.1, "beta": 0.2, "p1": 0.5, "p2": 0.4, "p3": 0.2}, "p3"),
        ({"alpha": 0.1, "beta": 0.2, "p0": 0.5, "p1": 0.4, "p3": 0.2}, "p0"),
        ({"alpha": 0.1, "beta": 0.2, "p1": 0.5, "p3": 0.2}, "p0"),
    ],
)
def test_invalid_parameters_name_the_field(kwargs: dict[str, float], field: str) -> None:
    with pytest.raises(InvalidParameterError) as excinfo:
        RiskChain.from_parameters(space_with(4, 2), **kwargs)
    assert excinfo.value.field == field


def test_rows_off_by_more_than_1e_12_are_rejected_not_renormalised() -> None:
    chain = RiskChain.from_parameters(space_with(3, 2), alpha=0.1, beta=0.2, p0=0.5, p3=0.1)
    P = chain.transition_matrix()
    P[2, 2] += 2e-12
    with pytest.raises(InvalidParameterError) as excinfo:
        validate_transition_matrix(P)
    assert excinfo.value.field == "transition_matrix[2]"
    P[2, 2] -= 2e-12
    P[1, 3] = -0.0  # a negative zero is a zero
    validate_transition_matrix(P)
    P[1, 3] = -1e-3
    with pytest.raises(InvalidParameterError) as excinfo:
        validate_transition_matrix(P)
    assert excinfo.value.field == "transition_matrix[1][3]"


def test_gamma_within_the_row_tolerance_of_one_is_accepted() -> None:
    chain = RiskChain.from_parameters(space_with(3, 2), alpha=0.3, beta=0.7 + 1e-16, p0=0.5, p3=0.1)
    assert np.all(chain.up >= 0.0)
    validate_transition_matrix(chain.transition_matrix())


@given(
    alpha=st.floats(0.0, 1.0),
    beta_share=st.floats(0.0, 1.0),
    p0=st.floats(0.0, 1.0),
    p3=st.floats(0.0, 1.0),
    D=st.integers(1, 40),
    c_share=st.floats(0.0, 1.0),
)
def test_every_valid_chain_is_stochastic(
    alpha: float, beta_share: float, p0: float, p3: float, D: int, c_share: float
) -> None:
    c = 1 + min(D - 1, int(c_share * D))
    chain = RiskChain.from_parameters(
        space_with(D, c), alpha=alpha, beta=beta_share * (1.0 - alpha), p0=p0, p3=p3
    )
    P = chain.transition_matrix()
    assert np.all((P >= 0.0) & (P <= 1.0))
    np.testing.assert_allclose(P.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    # The bands are the matrix: what the O(D) solver sees is what eq. 11 says.
    rows = np.arange(D + 1)
    np.testing.assert_array_equal(chain.up, P[rows, rows + 1])
    np.testing.assert_array_equal(chain.down[1:], P[rows[1:], rows[1:] - 1])
    assert chain.down[0] == P[0, D + 2]


_probability_or_edge = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(1e-9, 1.0))


@given(
    alpha=_probability_or_edge,
    beta_share=_probability_or_edge,
    D=st.integers(1, 40),
    c_share=st.floats(0.0, 1.0),
)
def test_the_log_ratios_are_those_of_the_bands(
    alpha: float, beta_share: float, D: int, c_share: float
) -> None:
    """chain_log_ratios against log(down / up) of chain_bands' rows 1..D, with its +inf
    where up = 0 (edges included: alpha = 0, gamma = 1, gamma = 0). 1e-15 relative and
    absolute: a difference of two logarithms against the logarithm of a quotient, each
    within a few eps of the logarithms' size."""
    c = 1 + min(D - 1, int(c_share * D))
    beta = beta_share * (1.0 - alpha)
    space = space_with(D, c)
    up, down, _ = chain_bands(space, alpha, beta, 0.5, 0.25, 0.25)
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = np.where(up[1:] == 0.0, np.inf, np.log(down[1:] / up[1:]))
    got = chain_log_ratios(space, alpha, beta)
    assert got.shape == (D,)
    finite = np.isfinite(expected)
    np.testing.assert_array_equal(got[~finite], expected[~finite])
    np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-15, atol=1e-15)


def test_the_log_ratios_broadcast_like_the_bands() -> None:
    space = space_with(8, 2)
    alpha = np.array([[0.01], [0.2]])
    beta = np.array([0.1, 0.3, 0.5])
    got = chain_log_ratios(space, alpha, beta)
    assert got.shape == (2, 3, 8)
    for i in range(2):
        for j in range(3):
            np.testing.assert_array_equal(got[i, j], chain_log_ratios(space, alpha[i, 0], beta[j]))
