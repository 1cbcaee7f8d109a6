"""The Gauss rules of a Beta distribution (in the probability, in the log-odds, on a truncated
range) against independent references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, special, stats

from models import InvalidParameterError
from models.credibility import BetaPrior
from models.quadrature import (
    JacobiMatrix,
    _lanczos,
    beta_jacobi,
    beta_quadrature,
    logit_beta_jacobi,
    logit_beta_quadrature,
    truncated_beta_jacobi,
)


@pytest.mark.parametrize(
    ("a", "b"), [(2.0, 8.0), (0.5, 0.5), (1.0, 1.0), (0.3, 5.0), (1e4, 1e5), (1e6, 9e6)]
)
def test_the_beta_rule_integrates_moments_exactly(a: float, b: float) -> None:
    """Gauss-Jacobi with n nodes is exact for polynomials of degree 2n - 1: the first three
    moments against scipy's, also where scipy's own roots_jacobi overflows (a + b > 1e4)."""
    x, w = beta_quadrature(BetaPrior(a, b), 8)
    reference = stats.beta(a, b)
    assert w.sum() == pytest.approx(1.0, rel=1e-14)
    for order in (1, 2, 3):
        # 1e-12: the weights' rounding (eigenvectors), times the moments' range.
        assert float(w @ x**order) == pytest.approx(reference.moment(order), rel=1e-12)


def test_a_rule_with_fewer_nodes_comes_from_the_same_jacobi_matrix() -> None:
    """The Jacobi matrices of a distribution are nested: the leading m x m block of the
    n-node matrix is the m-node one, so both rules of an error estimate come from one."""
    prior = BetaPrior(26.0, 74.0)
    matrix = beta_jacobi(prior, 12)
    for m in (1, 6, 12):
        nodes, weights = matrix.rule(m)
        alone = beta_quadrature(prior, m)
        # Same matrix block, same LAPACK call: equal up to the eigensolver's rounding.
        np.testing.assert_allclose(nodes, alone[0], rtol=1e-14)
        np.testing.assert_allclose(weights, alone[1], rtol=1e-12)
    with pytest.raises(InvalidParameterError, match="nodes"):
        matrix.rule(13)


@pytest.mark.parametrize(
    ("a", "b"),
    [(5.0, 330.0), (1.5, 150.0), (0.4, 20.0), (40.0, 10.0), (2.0, 2.0), (3e5, 7e5), (1e6, 9e6)],
)
def test_the_logit_rule_integrates_the_cumulants_of_logit_beta(a: float, b: float) -> None:
    """U = logit X, X ~ Beta(a, b), has cumulants k_n = psi^(n-1)(a) + (-1)^n psi^(n-1)(b)
    (polygamma): the rule's first four central moments against them, for thin, very
    skewed and very narrow posteriors. 1e-9 relative: the grid's trapezoid error and its
    e^-40 tails are far below it; the rule itself is exact for these degrees."""
    u, w = logit_beta_quadrature(BetaPrior(a, b), 8)
    assert w.sum() == pytest.approx(1.0, rel=1e-14)
    k1 = special.digamma(a) - special.digamma(b)
    k2, k3, k4 = (
        special.polygamma(n - 1, a) + (-1) ** n * special.polygamma(n - 1, b) for n in (2, 3, 4)
    )
    centred = u - k1
    assert float(w @ u) == pytest.approx(k1, rel=1e-9, abs=1e-9 * math.sqrt(k2))
    assert float(w @ centred**2) == pytest.approx(k2, rel=1e-9)
    assert float(w @ centred**3) == pytest.approx(k3, rel=1e-8, abs=1e-9 * k2**1.5)
    assert float(w @ centred**4) == pytest.approx(k4 + 3 * k2 * k2, rel=1e-8)


@pytest.mark.parametrize(
    ("a", "b", "low", "high"),
    [
        (16.0, 24.0, 0.4, 1.0),  # above an override's kink
        (16.0, 24.0, 0.0, 0.4),  # below it
        (3.0, 9.0, 0.05, 0.3),  # both ends cut
        (2000.0, 3000.0, 0.395, 0.41),  # a narrow posterior cut through its middle
        (1.5, 150.0, 0.0, 0.002),  # a thin one cut in its left tail
    ],
)
def test_the_truncated_rule_integrates_the_truncated_moments(
    a: float, b: float, low: float, high: float
) -> None:
    """E[X^k | low <= X <= high] = B(a + k, b) / B(a, b) (I_high(a + k, b) - I_low(a + k, b))
    / (I_high(a, b) - I_low(a, b)), by scipy's regularised incomplete Beta: the first three
    moments to 1e-10 relative (the composite Gauss-Legendre discretisation is exact to
    rounding for a smooth density; the rule is exact for these degrees)."""
    x, w = truncated_beta_jacobi(BetaPrior(a, b), 6, low, high).rule()
    assert np.all((x >= low) & (x <= high))
    mass = special.betainc(a, b, high) - special.betainc(a, b, low)
    for k in (1, 2, 3):
        part = special.betainc(a + k, b, high) - special.betainc(a + k, b, low)
        expected = math.exp(special.betaln(a + k, b) - special.betaln(a, b)) * part / mass
        assert float(w @ x**k) == pytest.approx(expected, rel=1e-10)


@pytest.mark.parametrize(("a", "b"), [(0.1, 0.1), (0.1, 1e6), (1e6, 0.1), (0.1, 1.0), (1e6, 1e6)])
def test_the_logit_rule_at_the_manual_priors_extreme_shapes(a: float, b: float) -> None:
    """The shapes a manual prior may give run from 0.1 to 10^6: with 24 nodes (what a rule
    refined once takes) the rule's first four central moments are still the polygamma
    cumulants', to 1e-8 relative (the compiled Lanczos, on grids of up to 15,000 points)."""
    u, w = logit_beta_jacobi(BetaPrior(a, b), 24).rule()
    k1 = special.digamma(a) - special.digamma(b)
    k2, k3, k4 = (
        special.polygamma(n - 1, a) + (-1) ** n * special.polygamma(n - 1, b) for n in (2, 3, 4)
    )
    centred = u - k1
    assert float(w @ u) == pytest.approx(k1, abs=1e-8 * math.sqrt(k2))
    assert float(w @ centred**2) == pytest.approx(k2, rel=1e-8)
    assert float(w @ centred**3) == pytest.approx(k3, abs=1e-8 * k2**1.5)
    assert float(w @ centred**4) == pytest.approx(k4 + 3 * k2 * k2, rel=1e-8)


@pytest.mark.parametrize(
    ("a", "b", "low", "high"),
    [
        (1e6, 0.1, 0.0, 1 - 1e-6),  # gamma below an override's kink: 2% of the mass
        (1e6, 0.1, 1 - 1e-6, 1.0),  # and above it
        (0.1, 0.1, 0.3, 1.0),  # a U-shaped theta above a gamma node's bound
        (0.1, 1e6, 0.0, 1e-7),  # a theta near 0 cut in its bulk
        (0.1, 1e6, 1e-7, 1.0),
    ],
)
def test_the_truncated_rule_at_the_manual_priors_extreme_shapes(
    a: float, b: float, low: float, high: float
) -> None:
    """As above, for the Gauss rules an override's cut takes at the extreme shapes, with 24
    nodes: the first three moments to 1e-8 (scipy's incomplete Beta itself is good to about
    1e-9 at these shapes)."""
    x, w = truncated_beta_jacobi(BetaPrior(a, b), 24, low, high).rule()
    mass = special.betainc(a, b, high) - special.betainc(a, b, low)
    for k in (1, 2, 3):
        part = special.betainc(a + k, b, high) - special.betainc(a + k, b, low)
        expected = math.exp(special.betaln(a + k, b) - special.betaln(a, b)) * part / mass
        assert float(w @ x**k) == pytest.approx(expected, rel=1e-8)


def test_a_truncated_range_must_hold_mass() -> None:
    with pytest.raises(InvalidParameterError, match="no mass"):
        truncated_beta_jacobi(BetaPrior(2000.0, 3000.0), 6, 0.9, 1.0)  # 60 sd above the mean
    # Inside the logit grid, but every point of the range beyond the e^-40 tails (the weights
    # underflowed to 0, and the rule's centre was 0 / 0: found by Hypothesis through a quote
    # whose beta override cut theta's posterior there).
    with pytest.raises(InvalidParameterError, match="no mass"):
        truncated_beta_jacobi(BetaPrior(5646.0, 2.0), 6, 0.0, 0.8347246651298244)
    with pytest.raises(InvalidParameterError, match="low"):
        truncated_beta_jacobi(BetaPrior(2.0, 3.0), 6, 0.5, 0.5)


def test_the_logit_rule_converges_where_gauss_jacobi_does_not() -> None:
    """E[1 / (1 + K p / (1 - p))] for p ~ Beta(3, 1000) (h0's shape in p3, K = 10^5): a pole
    at p = 0 for Gauss-Jacobi in p, a sigmoid in logit p. The reference is scipy's adaptive
    quad on the Beta density (to 1e-12); docs/model.md's figures (section 10), within a factor 3."""

    def h(p: np.ndarray) -> np.ndarray:
        result: np.ndarray = 1 / (1 + 1e5 * p / (1 - p))
        return result

    prior = BetaPrior(3.0, 1000.0)
    reference = integrate.quad(
        lambda p: float(h(np.array(p)) * stats.beta.pdf(p, 3.0, 1000.0)),
        0,
        1,
        points=[prior.mean],
        limit=1000,
        epsabs=0,
        epsrel=1e-12,
    )[0]
    x, wx = beta_quadrature(prior, 8)
    u, wu = logit_beta_quadrature(prior, 8)
    jacobi_error = abs(float(wx @ h(x)) - reference) / reference
    logit_error = abs(float(wu @ h(special.expit(u))) - reference) / reference
    assert 0.7e-2 < jacobi_error < 6e-2
    assert logit_error < 6e-7


@pytest.mark.parametrize(("a", "b"), [(1e-300, 1e-300), (1e-12, 1e-12), (1e-300, 1.0), (0.1, 1e6)])
def test_beta_jacobi_of_extreme_shapes_reproduces_the_beta_moments(a: float, b: float) -> None:
    # With p = b - 1 and q = a - 1 rounding to -1 the recurrence divided 0 by 0 (a prior of
    # a = b = 1e-300 made every quote a 500). A 2-node Gauss rule is exact for degree 3:
    # E[X^n] = prod_{i < n} (a + i) / (a + b + i), to rounding.
    nodes, weights = beta_quadrature(BetaPrior(a, b), 2)
    for n in range(4):
        moment = math.prod((a + i) / (a + b + i) for i in range(n))
        assert float(weights @ nodes**n) == pytest.approx(moment, rel=1e-9, abs=1e-300)


def test_lanczos_ends_where_the_measure_has_fewer_points_than_nodes() -> None:
    """A discrete measure on three points has three orthogonal polynomials: asked for six
    nodes, the recurrence breaks down after three, and the three-node rule is the measure
    itself (its points and weights, to rounding), not 0 / 0."""
    points = np.array([-1.0, 0.25, 2.0, 5.0, 7.0])
    weights = np.array([0.2, 0.5, 0.3, 0.0, 0.0])
    diagonal, off = _lanczos(points, weights, 6)
    assert (diagonal.size, off.size) == (3, 2)
    x, w = JacobiMatrix(diagonal=diagonal, off=off, shift=0.0, scale=1.0).rule()
    assert x == pytest.approx(points[:3], abs=1e-12)
    assert w == pytest.approx(weights[:3], abs=1e-12)
