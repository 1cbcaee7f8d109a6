"""Elasticities of h(0) against independent references (`models.sensitivity`).

References: central differences of `exit_analysis`'s h(0); a dense float64 solve of the
derivative system (I - Q) dh = dQ h + dr, with dQ and dr from the chain's rows (eq. 10-11) by
complex-step differentiation; the gambler's-ruin form of h(0) in mpmath, differentiated by mpmath at
50+ digits; two D = 2 chains by hand; and properties (signs, bounds, the level sets of h(0)).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction
from typing import Any

import mpmath
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from numpy.typing import NDArray

from models import (
    H0Elasticities,
    InvalidParameterError,
    RiskChain,
    StateSpace,
    exit_analysis,
    h0_elasticities,
    h0_elasticities_over_p0,
)

PARAMETERS = ("alpha", "beta", "p0", "p3")


def space_of(D: int, c: int) -> StateSpace:
    return StateSpace(
        frame_period_s=0.05, detect_s=0.5 + 0.1 * D, deadline_s=0.5, n_intervals=D, conflict_state=c
    )


def elasticity_values(e: H0Elasticities) -> dict[str, float]:
    return {name: getattr(e, name) for name in PARAMETERS}


def term_magnitudes(space: StateSpace, point: dict[str, float]) -> dict[str, float]:
    """Per parameter, sum over rows of s(i) (|d log u_i| + |d log d_i|), from `exit_analysis`.

    The scale a float64 result can be held to: e_alpha and e_beta are a difference of the
    relaxation and tension rows' terms (and, in the linear system, of row c's two equal ones),
    and a difference near 0 keeps only its absolute error.
    """
    D, c = space.n_intervals, space.conflict_state
    alpha, beta, p0, p3 = (point[name] for name in PARAMETERS)
    chain = RiskChain.from_parameters(space, **point)
    s = exit_analysis(chain).safe_probability[: D + 1]
    keep, gamma = 1.0 - alpha - beta, alpha + beta
    off_c = float(s[1:c].sum() + s[c + 1 :].sum())
    return {
        "alpha": off_c * (1.0 + alpha / keep) + float(s[c]) * 2.0 * alpha / gamma,
        "beta": off_c * beta / keep + float(s[c]) * 2.0 * beta / gamma,
        "p0": float(s[0]) * p0 / (1.0 - p0),
        "p3": float(s[0]) / (1.0 - p3),
    }


def assert_within(
    ours: H0Elasticities, reference: dict[str, float], scale: dict[str, float], tolerance: float
) -> None:
    for name in PARAMETERS:
        value, expected = getattr(ours, name), reference[name]
        bound = tolerance * max(abs(expected), scale[name])
        assert abs(value - expected) <= bound, f"{name}: {value!r} vs {expected!r} (> {bound})"


def random_point(rng: np.random.Generator) -> tuple[StateSpace, dict[str, float]]:
    """A chain away from the boundaries, where differences and dense solves are well-posed."""
    D = int(rng.integers(1, 17))
    c = int(rng.integers(1, D + 1))
    alpha = float(rng.uniform(0.005, 0.3))
    point = {
        "alpha": alpha,
        "beta": float(rng.uniform(0.0, 0.9 - alpha)),  # keep = 1 - gamma >= 0.1
        "p0": float(rng.uniform(0.05, 0.95)),
        "p3": float(rng.uniform(0.005, 0.5)),
    }
    return space_of(D, c), point


PAPER_POINT = {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}
RARE_SPACE = StateSpace(
    frame_period_s=0.02, detect_s=7.0, deadline_s=0.8, n_intervals=31, conflict_state=2
)
RARE_POINT = {"alpha": 1e-4, "beta": 0.2, "p0": 0.95, "p3": 0.01}  # h(0) < 1e-100


def central_differences(space: StateSpace, point: dict[str, float]) -> dict[str, float]:
    """d log h(0) / d log theta by central differences in log theta, relative step 1e-5."""
    step = 1e-5
    result = {}
    for name in PARAMETERS:
        logs = []
        for sign in (1.0, -1.0):
            moved = dict(point, **{name: point[name] * math.exp(sign * step)})
            chain = RiskChain.from_parameters(space, **moved)
            logs.append(math.log(exit_analysis(chain).h0))
        result[name] = (logs[0] - logs[1]) / (2.0 * step)
    return result


FD_CASES = [
    *(random_point(np.random.default_rng(seed)) for seed in range(30)),
    *((StateSpace.from_config(conflict_state=c), PAPER_POINT) for c in range(1, 9)),
    (RARE_SPACE, RARE_POINT),
]


@pytest.mark.parametrize(("space", "point"), FD_CASES)
def test_central_differences_of_exit_analysis(space: StateSpace, point: dict[str, float]) -> None:
    ours = h0_elasticities(space, **point)
    # 1e-6: the step's truncation error is ~1e-10 times the third log-derivative, and rounding
    # in log h(0) (~1e-14 absolute, even at h(0) < 1e-100) over 2e-5 adds ~1e-9.
    assert_within(ours, central_differences(space, point), term_magnitudes(space, point), 1e-6)


def test_the_paper_experiment_has_an_alpha_elasticity_of_either_sign() -> None:
    """Section 4's chain (D = 8): more errors raise h(0) at the 2.0 s threshold (c = 2) and
    lower it at 1.4 s (c = 5), although there the accident is reachable only through errors:
    the four tension rows' extra steps back outweigh the three relaxation rows' steps up."""
    at_2_0_s = h0_elasticities(StateSpace.from_config(conflict_threshold_s=2.0), **PAPER_POINT)
    at_1_4_s = h0_elasticities(StateSpace.from_config(conflict_threshold_s=1.4), **PAPER_POINT)
    assert at_2_0_s.alpha > 5.0
    assert -0.01 < at_1_4_s.alpha < -0.005
    fd = central_differences(StateSpace.from_config(conflict_threshold_s=1.4), PAPER_POINT)
    assert fd["alpha"] == pytest.approx(at_1_4_s.alpha, rel=1e-6)  # the sign is real


def spec_transient_block(
    D: int, c: int, alpha: Any, beta: Any, p0: Any, p3: Any
) -> tuple[NDArray[Any], NDArray[Any]]:
    """Q on states 0..D and r (one step to the crash) from the chain's rows (eq. 10-11), for any
    number type.

    Written from the table, not from `models.chain`; 1 - gamma is not clipped at 0, so that
    complex-step differentiation sees the polynomial entries.
    """
    gamma = alpha + beta
    dtype = np.result_type(*(np.asarray(v) for v in (alpha, beta, p0, p3)))
    Q = np.zeros((D + 1, D + 1), dtype=dtype)
    r = np.zeros(D + 1, dtype=dtype)
    Q[0, 0] = (1 - p3) * p0
    Q[0, 1] = (1 - p3) * (1 - p0)
    for i in range(1, D + 1):
        if i < c:
            down, stay, up = alpha, beta, 1 - gamma
        elif i == c:
            down, stay, up = gamma / 2, 1 - gamma, gamma / 2
        else:
            down, stay, up = 1 - gamma, beta, alpha
        Q[i, i - 1] = down
        Q[i, i] = stay
        if i < D:
            Q[i, i + 1] = up
        else:
            r[i] = up
    return Q, r


def dense_derivative_system(space: StateSpace, point: dict[str, float]) -> dict[str, float]:
    """theta dh(0) / h(0) from (I - Q) dh = dQ h + dr, densely; dQ, dr by complex step
    (exact to rounding: the entries are polynomials, so no difference is taken)."""
    D, c = space.n_intervals, space.conflict_state
    Q, r = spec_transient_block(D, c, *(point[name] for name in PARAMETERS))
    identity = np.eye(D + 1)
    h = np.linalg.solve(identity - Q, r)
    result = {}
    for name in PARAMETERS:
        tiny = 1e-30
        moved = dict(point, **{name: point[name] + 1j * tiny})
        Q_c, r_c = spec_transient_block(D, c, *(moved[n] for n in PARAMETERS))
        dQ, dr = Q_c.imag / tiny, r_c.imag / tiny
        dh = np.linalg.solve(identity - Q, dQ @ h + dr)
        result[name] = point[name] * float(dh[0]) / float(h[0])
    return result


@pytest.mark.parametrize("seed", range(30))
def test_a_dense_solve_of_the_derivative_system(seed: int) -> None:
    space, point = random_point(np.random.default_rng(100 + seed))
    ours = h0_elasticities(space, **point)
    # 1e-9: dense LU is good to about cond(I - Q) eps of the scale, which on these chains
    # (keep >= 0.1, p3 >= 0.005, D <= 16) is at most ~3e-10; ours is good to a few D eps.
    assert_within(ours, dense_derivative_system(space, point), term_magnitudes(space, point), 1e-9)


def mp_h0(D: int, c: int, alpha: Any, beta: Any, p0: Any, p3: Any) -> Any:
    """The gambler's-ruin form of `models.exit.exit_probabilities_from_zero` in mpmath,
    h(0) = 1 / (1 + sum_j prod_{i <= j} d_i / u_i), with the bands of the chain's rows (eq.
    10-11)."""
    gamma = alpha + beta
    keep = 1 - gamma
    up = [(1 - p3) * (1 - p0)]
    down = [p3]
    for i in range(1, D + 1):
        if i < c:
            up.append(keep)
            down.append(alpha)
        elif i == c:
            up.append(gamma / 2)
            down.append(gamma / 2)
        else:
            up.append(alpha)
            down.append(keep)
    total = mpmath.mpf(1)
    product = mpmath.mpf(1)
    for u, d in zip(up, down, strict=True):
        product *= d / u
        total += product
    return 1 / total


def mp_elasticities(space: StateSpace, point: dict[str, float]) -> dict[str, float]:
    """theta h'(theta) / h(0) by mpmath's numerical differentiation at 50 digits."""
    D, c = space.n_intervals, space.conflict_state
    result = {}
    with mpmath.workdps(50):
        exact = {name: mpmath.mpf(point[name]) for name in PARAMETERS}
        h0 = mp_h0(D, c, *exact.values())
        for name in PARAMETERS:

            def h0_of(x: Any, name: str = name) -> Any:
                return mp_h0(D, c, *dict(exact, **{name: x}).values())

            result[name] = float(exact[name] * mpmath.diff(h0_of, exact[name]) / h0)
    return result


def random_paper_point(rng: np.random.Generator) -> tuple[StateSpace, dict[str, float]]:
    """As test_exit's random chains: D up to 40, alpha down to 1e-6 (h(0) far below 1e-50)."""
    D = int(rng.integers(1, 41))
    alpha = float(10.0 ** rng.uniform(-6, -0.7))
    point = {
        "alpha": alpha,
        "beta": float(rng.uniform(0.0, 1.0 - alpha)),
        "p0": float(rng.uniform(0.01, 0.999)),
        "p3": float(10.0 ** rng.uniform(-5, -0.5)),
    }
    return space_of(D, int(rng.integers(1, D + 1))), point


@pytest.mark.parametrize("seed", range(40))
def test_mpmath_derivative_of_the_gamblers_ruin_form(seed: int) -> None:
    space, point = random_paper_point(np.random.default_rng(200 + seed))
    # 1e-10, docs/model.md's accuracy for h (section 5): ours has a few D eps of the scale, mpmath
    # 30+ digits.
    assert_within(
        h0_elasticities(space, **point),
        mp_elasticities(space, point),
        term_magnitudes(space, point),
        1e-10,
    )


def test_rare_accident_far_below_1e_50_is_exact() -> None:
    ours = h0_elasticities(RARE_SPACE, **RARE_POINT)
    assert 0.0 < ours.h0 < 1e-100
    reference = mp_elasticities(RARE_SPACE, RARE_POINT)
    for name in PARAMETERS:
        # 1e-12: no cancellation at this point (c = 2), so every figure is relative-exact.
        assert getattr(ours, name) == pytest.approx(reference[name], rel=1e-12), name


def test_an_underflowed_h0_keeps_exact_elasticities() -> None:
    """h(0) below 1e-308 flushes to 0, but no formula divides by it."""
    space = StateSpace(
        frame_period_s=0.001, detect_s=100.8, deadline_s=0.8, n_intervals=1000, conflict_state=2
    )
    ours = h0_elasticities(space, **PAPER_POINT)
    assert ours.h0 == 0.0
    assert ours.accident_reachable
    reference = mp_elasticities(space, PAPER_POINT)
    for name in PARAMETERS:
        # 1e-11: a thousand rows of solver rounding, no cancellation (c = 2).
        assert getattr(ours, name) == pytest.approx(reference[name], rel=1e-11), name


def test_hand_computed_d2_cases() -> None:
    """D = 2, alpha = 1/10, beta = 3/10, p0 = 1/2, p3 = 1/5, with rho = p3 / ((1-p3)(1-p0)) = 1/2.

    c = 1: h(0) = 1 / (1 + rho (2 + (1-gamma)/alpha)) = 1/5 (test_exit's hand case), and
    -theta dlog(denominator)/dtheta gives e_alpha = rho (1-beta) / (alpha S) = 7/10,
    e_beta = rho beta / (alpha S) = 3/10, e_p0 = -(p0/(1-p0))(1 - h0) = -4/5,
    e_p3 = -(1 - h0)/(1 - p3) = -1, with S = 5.
    c = 2: h(0) = 1 / (1 + rho (1 + 2 alpha/(1-gamma))) = 3/5, S = 5/3, and
    e_alpha = -2 rho alpha (1-beta) / ((1-gamma)^2 S) = -7/60,
    e_beta = -2 rho alpha beta / ((1-gamma)^2 S) = -1/20, e_p0 = -2/5, e_p3 = -1/2.
    """
    expected = {
        1: (Fraction(1, 5), Fraction(7, 10), Fraction(3, 10), Fraction(-4, 5), Fraction(-1)),
        2: (Fraction(3, 5), Fraction(-7, 60), Fraction(-1, 20), Fraction(-2, 5), Fraction(-1, 2)),
    }
    for c, (h0, *elasticities) in expected.items():
        space = StateSpace(
            frame_period_s=0.1, detect_s=1.0, deadline_s=0.6, n_intervals=2, conflict_state=c
        )
        ours = h0_elasticities(space, alpha=0.1, beta=0.3, p0=0.5, p3=0.2)
        # 1e-13: alpha = 0.1 and beta = 0.3 are not exact binary numbers.
        assert ours.h0 == pytest.approx(float(h0), rel=1e-13)
        for name, value in zip(PARAMETERS, elasticities, strict=True):
            assert getattr(ours, name) == pytest.approx(float(value), rel=1e-13), (c, name)


@pytest.mark.parametrize(("space", "point"), FD_CASES[:10] + FD_CASES[30:])
def test_rescaling_alpha_and_beta_together(space: StateSpace, point: dict[str, float]) -> None:
    """d h(0) / dt of (alpha, beta) -> t (alpha, beta) at t = 1 is (e_alpha + e_beta) h(0)."""
    ours = h0_elasticities(space, **point)
    step = 1e-5
    values = []
    for t in (1.0 + step, 1.0 - step):
        moved = dict(point, alpha=t * point["alpha"], beta=t * point["beta"])
        values.append(exit_analysis(RiskChain.from_parameters(space, **moved)).h0)
    derivative = (values[0] - values[1]) / (2.0 * step)
    scale = term_magnitudes(space, point)
    # 1e-6, as for the single differences: a step of 1e-5 in t, on the sum of two scales.
    bound = 1e-6 * max(abs(ours.alpha + ours.beta), scale["alpha"] + scale["beta"]) * ours.h0
    assert abs(derivative - (ours.alpha + ours.beta) * ours.h0) <= bound


@given(
    alpha=st.floats(1e-4, 0.5),
    beta_share=st.floats(0.0, 1.0),
    move=st.floats(0.0, 1.0),
    p0=st.floats(0.0, 0.99),
    p3=st.floats(1e-4, 0.99),
    D=st.integers(1, 30),
    c_share=st.floats(0.0, 1.0),
)
def test_h0_depends_on_alpha_and_beta_only_through_alpha_over_one_minus_gamma(
    alpha: float,
    beta_share: float,
    move: float,
    p0: float,
    p3: float,
    D: int,
    c_share: float,
) -> None:
    """The identity behind (1 - beta) e_beta = beta e_alpha: each tension row's down/up ratio
    is r = alpha / (1 - gamma), each relaxation row's is 1 / r, and row c's is 1, so h(0) is
    constant where r is. Checked on exit_analysis alone, then on the elasticities."""
    space = space_of(D, 1 + min(D - 1, int(c_share * D)))
    beta = beta_share * (1.0 - alpha)
    keep = 1.0 - alpha - beta
    assume(keep >= 0.01)
    # alpha' between keeping 1 - gamma' >= 0.01 and beta' >= 0, with beta' for the same r.
    low, high = 0.01 * alpha / keep, alpha / (alpha + keep)
    alpha_moved = low + move * (high - low)
    beta_moved = 1.0 - alpha_moved - alpha_moved * keep / alpha
    assume(beta_moved >= 0.0)  # rounding at high
    h0, h0_moved = (
        exit_analysis(RiskChain.from_parameters(space, alpha=a, beta=b, p0=p0, p3=p3)).h0
        for a, b in ((alpha, beta), (alpha_moved, beta_moved))
    )
    # 1e-10: r itself moves by rounding, ~1e-16 / keep relative, times an elasticity <~ D/keep.
    assert h0_moved == pytest.approx(h0, rel=1e-10, abs=1e-300)
    ours = h0_elasticities(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    assert (1.0 - beta) * ours.beta == pytest.approx(beta * ours.alpha, rel=1e-13, abs=1e-300)


#: Zero, or far from the denormals, as in test_exit (a probability of 5e-324 is a trap state
#: in float arithmetic and not in the formulas).
def _probability(low: float = 1e-9) -> st.SearchStrategy[float]:
    return st.one_of(st.just(0.0), st.floats(low, 1.0), st.just(1.0))


@given(
    alpha=_probability(1e-6),
    beta_share=_probability(),
    p0=_probability(),
    p3=_probability(),
    D=st.integers(1, 30),
    c_share=st.floats(0.0, 1.0),
)
def test_signs_bounds_and_reachability(
    alpha: float, beta_share: float, p0: float, p3: float, D: int, c_share: float
) -> None:
    c = 1 + min(D - 1, int(c_share * D))
    space = space_of(D, c)
    beta = beta_share * (1.0 - alpha)
    ours = h0_elasticities(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    analysis = exit_analysis(RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3))
    assert ours.accident_reachable == bool(analysis.accident_reachable[0])
    assert ours.h0 == analysis.h0  # the same elimination of row 0, operation for operation
    values = elasticity_values(ours)
    if not ours.accident_reachable:
        assert all(math.isnan(v) for v in values.values())
        return
    assert all(math.isfinite(v) for v in values.values())
    # Closed forms in s(0) = 1 - h(0) of the whole chain (p0 and p3 move only row 0); 1e-13
    # for rounding.
    s0 = float(analysis.safe_probability[0])
    assert ours.p0 == pytest.approx(-s0 * p0 / (1.0 - p0), rel=1e-13, abs=1e-300)
    assert ours.p3 == pytest.approx(-s0 / (1.0 - p3), rel=1e-13, abs=1e-300)
    assert ours.p0 <= 0.0
    assert -1.0 / (1.0 - p3) <= ours.p3 <= 0.0
    # alpha and beta move h(0) through one ratio: equal signs, and none without rows off c.
    assert np.sign(ours.beta) in (0.0, np.sign(ours.alpha))
    if D == 1:
        assert ours.alpha == ours.beta == 0.0
    elif c == 1:
        assert ours.alpha >= 0.0  # no tension rows: an error only ever steps up
    elif c == D:
        assert ours.alpha <= 0.0  # no relaxation rows: an error only ever steps back


@pytest.mark.parametrize(
    ("D", "c", "point", "reason"),
    [
        (8, 2, dict(PAPER_POINT, p0=1.0), "state 0 is never left"),
        (8, 2, dict(PAPER_POINT, p3=1.0), "every trip ends at once"),
        (8, 2, dict(PAPER_POINT, alpha=0.0), "relaxation rows never step up"),
        (8, 3, dict(PAPER_POINT, alpha=0.5, beta=0.5), "gamma = 1: tension rows never step up"),
        (8, 8, dict(PAPER_POINT, alpha=0.0, beta=0.0), "gamma = 0: row c is never left"),
    ],
)
def test_unreachable_accident_gives_nan_and_the_flag(
    D: int, c: int, point: dict[str, float], reason: str
) -> None:
    ours = h0_elasticities(space_of(D, c), **point)
    assert not ours.accident_reachable, reason
    assert ours.h0 == 0.0
    assert all(math.isnan(v) for v in elasticity_values(ours).values())


@pytest.mark.parametrize(
    ("D", "c", "point"),
    [
        (8, 2, dict(PAPER_POINT, p0=0.0)),  # e_p0 = 0
        (8, 2, dict(PAPER_POINT, p3=0.0)),  # no trip ends: h(0) = 1, all 0
        (8, 2, dict(PAPER_POINT, beta=0.0)),  # e_beta = 0
        (8, 8, dict(PAPER_POINT, alpha=0.0)),  # c = D: reachable without errors, e_alpha = 0
        (8, 1, dict(PAPER_POINT, alpha=0.25, beta=0.75)),  # gamma = 1, c = 1: rows > 1 crash
        (1, 1, dict(PAPER_POINT, alpha=0.25, beta=0.75)),  # gamma = 1, D = 1
        (5, 1, dict(PAPER_POINT, alpha=0.25, beta=0.75, p3=0.0)),  # both
    ],
)
def test_boundaries_give_the_derivative_of_the_rational_function(
    D: int, c: int, point: dict[str, float]
) -> None:
    """At the edge of the parameter set, (S1)'s limit is the derivative of h(0) as the
    rational function it is (mpmath differentiates it two-sided, outside the set too)."""
    space = space_of(D, c)
    ours = h0_elasticities(space, **point)
    assert ours.accident_reachable
    reference = mp_elasticities(space, point)
    for name in PARAMETERS:
        # 1e-12: no cancellation at these points.
        assert getattr(ours, name) == pytest.approx(reference[name], rel=1e-12, abs=1e-15), name


def test_gamma_one_is_the_one_sided_derivative_from_inside() -> None:
    """At gamma = 1 (c = 1) the rescaling t (alpha, beta) can only shrink: a one-sided
    second-order difference from t < 1 agrees with e_alpha + e_beta."""
    space, point = space_of(8, 1), dict(PAPER_POINT, alpha=0.25, beta=0.75)
    ours = h0_elasticities(space, **point)
    step = 1e-5
    logs = [
        math.log(
            exit_analysis(
                RiskChain.from_parameters(
                    space, **dict(point, alpha=t * point["alpha"], beta=t * point["beta"])
                )
            ).h0
        )
        for t in (1.0, 1.0 - step, 1.0 - 2.0 * step)
    ]
    one_sided = (3.0 * logs[0] - 4.0 * logs[1] + logs[2]) / (2.0 * step)
    # 1e-6: truncation ~1e-10 times the third derivative, rounding ~1e-14 / 1e-5.
    assert one_sided == pytest.approx(ours.alpha + ours.beta, rel=1e-6)


def test_many_p0_values_at_once_are_each_the_single_answer() -> None:
    space = StateSpace.from_config(conflict_state=3)
    p0_values = [0.0, 0.2, 0.9, 0.999, 1.0]
    many = h0_elasticities_over_p0(space, p0_values, alpha=0.02, beta=0.34, p3=0.01)
    for i, p0 in enumerate(p0_values):
        single = h0_elasticities(space, alpha=0.02, beta=0.34, p0=p0, p3=0.01)
        item = many.item(i)
        assert item.accident_reachable == single.accident_reachable
        for name in (*PARAMETERS, "h0"):
            # The same operations on the same numbers: equal, NaN included.
            assert np.array_equal(getattr(item, name), getattr(single, name), equal_nan=True)
    assert list(many.accident_reachable) == [True, True, True, True, False]
    assert not many.alpha.flags.writeable


def test_input_is_validated_with_the_field() -> None:
    space = StateSpace.from_config()
    cases: list[tuple[Callable[[], object], str]] = [
        (lambda: h0_elasticities_over_p0(space, [0.5, 0.2, 1.5], **_ABP), "p0[2]"),
        (lambda: h0_elasticities_over_p0(space, [0.5, math.nan], **_ABP), "p0[1]"),
        (lambda: h0_elasticities_over_p0(space, [], **_ABP), "p0"),
        (lambda: h0_elasticities_over_p0(space, [[0.5]], **_ABP), "p0"),
        (lambda: h0_elasticities(space, alpha=0.6, beta=0.6, p0=0.5, p3=0.1), "beta"),
        (lambda: h0_elasticities(space, alpha=0.1, beta=0.3, p0=-0.1, p3=0.1), "p0"),
        (lambda: h0_elasticities(space, alpha=0.1, beta=0.3, p0=0.5, p3=2.0), "p3"),
    ]
    for call, field in cases:
        with pytest.raises(InvalidParameterError) as excinfo:
            call()
        assert excinfo.value.field == field


_ABP = {"alpha": 0.02, "beta": 0.34, "p3": 0.01}
