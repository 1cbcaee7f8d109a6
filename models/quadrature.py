"""Gauss rules for integrals over a Beta distribution (docs/model.md, section 10): in the
probability, in its log-odds, and on a truncated range.

Each rule comes from a Jacobi matrix (`JacobiMatrix`: one matrix serves a rule and the one with
half its nodes): Gauss-Jacobi in the probability (`beta_jacobi`, `beta_quadrature`), for
integrands that are ratios of polynomials in it; Gauss in the log-odds (`logit_beta_jacobi`,
`logit_beta_quadrature`), for integrands with a pole at an end of the support that are smooth
in the log-odds; and Gauss on a truncated range (`truncated_beta_jacobi`), so that no rule
integrates across a kink.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre
from numpy.typing import NDArray
from scipy import special
from scipy.linalg import lapack

from models._kernels.lanczos import lanczos
from models.credibility import BetaPrior
from models.errors import InvalidParameterError

#: How far below its peak (in log) a density's tail is cut off by `logit_beta_jacobi`.
_TAIL_LOG = 40.0


@dataclass(frozen=True, slots=True)
class JacobiMatrix:
    """The recurrence of a distribution's orthonormal polynomials, as the symmetric
    tridiagonal (Jacobi) matrix in a variable t with x = shift + scale t. The Gauss rule
    with m nodes (Golub-Welsch) comes from its leading m x m block, for any m up to its
    size: a rule and the one with half its nodes (an error estimate) share one matrix."""

    diagonal: NDArray[np.float64]
    off: NDArray[np.float64]
    """The off-diagonal, one shorter than the diagonal."""
    shift: float
    scale: float

    def __post_init__(self) -> None:
        if self.off.shape != (max(self.diagonal.size - 1, 0),):
            raise InvalidParameterError(
                "off",
                self.off.shape,
                f"must be one shorter than the diagonal {self.diagonal.shape}",
            )
        for band in (self.diagonal, self.off):
            band.flags.writeable = False

    @property
    def size(self) -> int:
        """The most nodes a rule from this matrix can have."""
        return int(self.diagonal.size)

    def rule(self, nodes: int | None = None) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gauss nodes (in x) and weights (summing to 1) with `nodes` nodes (all by default):
        exact for polynomials of degree 2 nodes - 1."""
        n = self.size if nodes is None else nodes
        if not 1 <= n <= self.size:
            raise InvalidParameterError("nodes", n, f"must lie in 1..{self.size}")
        if n == 1:
            return np.array([self.shift + self.scale * self.diagonal[0]]), np.ones(1)
        t, vectors, info = lapack.dstev(self.diagonal[:n], self.off[: n - 1], compute_v=1)
        if info != 0:  # pragma: no cover - LAPACK's QL iteration does not fail on these
            raise InvalidParameterError("nodes", n, f"LAPACK stev failed (info {info})")
        weights = vectors[0] ** 2
        return self.shift + self.scale * np.asarray(t, dtype=np.float64), weights / weights.sum()


def beta_jacobi(prior: BetaPrior, nodes: int) -> JacobiMatrix:
    """The Jacobi matrix of Beta(a, b) (Gauss-Jacobi in X), written out from the Jacobi
    polynomials' recurrence because scipy's `roots_jacobi` overflows its scale beyond a + b
    of a few thousand, which a posterior on many frames reaches."""
    if nodes < 1:
        raise InvalidParameterError("nodes", nodes, "must be >= 1")
    # Jacobi weight (1 - t)^p (1 + t)^q on [-1, 1] with x = (1 + t) / 2, p = b - 1, q = a - 1.
    # Every factor is written in a and b (q - p = a - b, p + q + 2 = a + b, j + p = j - 1 + b),
    # not in p and q, which round to -1 for shapes near 0 (a = b = 1e-300 divided 0 by 0).
    a, b = prior.a, prior.b
    total, difference = a + b, a - b
    k = np.arange(nodes, dtype=np.float64)
    s = 2 * (k - 1) + total  # 2 k + p + q, exact at k = 1 where it is a + b
    diagonal = np.empty(nodes)
    diagonal[0] = difference / total  # (q^2 - p^2) / (s (s + 2)) at k = 0, s cancelled
    diagonal[1:] = difference * (total - 2) / (s[1:] * (s[1:] + 2))
    j = k[1:]
    s = 2 * (j - 1) + total
    # (j + p + q) / (s - 1) is 1 at j = 1 (removable where p + q = -1, as for Beta(1/2, 1/2)).
    ratio = np.ones_like(j)
    ratio[1:] = ((j[1:] - 2) + total) / (s[1:] - 1)
    # A product of square roots: a b underflows for shapes of 1e-300.
    off = (
        2
        * np.sqrt(j)
        * np.sqrt(j - 1 + b)
        * np.sqrt(j - 1 + a)
        * np.sqrt(ratio)
        / (s * np.sqrt(s + 1))
    )
    return JacobiMatrix(diagonal=diagonal, off=off, shift=0.5, scale=0.5)


def beta_quadrature(
    prior: BetaPrior, nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Jacobi nodes and weights (summing to 1) for E[f(X)], X ~ Beta(a, b): exact for
    polynomials of degree 2 nodes - 1 (`beta_jacobi`, then Golub-Welsch)."""
    return beta_jacobi(prior, nodes).rule()


def logit_beta_jacobi(prior: BetaPrior, nodes: int) -> JacobiMatrix:
    """The Jacobi matrix of U = logit X, X ~ Beta(a, b), whose density

        e^(a u) / (1 + e^u)^(a + b) / B(a, b)

    is smooth and log-concave, with tails e^(a u) and e^(-b u) (see `logit_beta_quadrature`).
    By the discretised Stieltjes procedure (Gautschi): the density on a trapezoid grid
    (`_LogitGrid`), then the recurrence of its orthonormal polynomials by Lanczos, in
    t = (u - mode) / s, s = (1/a + 1/b)^(1/2) the curvature scale at the mode log(a/b)."""
    if nodes < 1:
        raise InvalidParameterError("nodes", nodes, "must be >= 1")
    grid = _LogitGrid.of(prior)
    count = max(math.ceil((grid.high - grid.low) / grid.step) + 1, 4 * nodes + 1)
    u = np.linspace(grid.low, grid.high, count)
    log_w = grid.log_density(u)
    keep = log_w > -_TAIL_LOG
    diagonal, off = _lanczos((u[keep] - grid.mode) / grid.scale, np.exp(log_w[keep]), nodes)
    return JacobiMatrix(diagonal=diagonal, off=off, shift=grid.mode, scale=grid.scale)


def truncated_beta_jacobi(prior: BetaPrior, nodes: int, low: float, high: float) -> JacobiMatrix:
    """The Jacobi matrix of X ~ Beta(a, b) conditioned on low <= X <= high (Gauss in X there,
    as `beta_jacobi` on the whole of [0, 1]): where an override cuts a posterior, each side of
    the cut gets its own Gauss rule, so that no rule integrates across the kink. Discretised
    Stieltjes as `logit_beta_jacobi`, the density taken in u = logit x by composite
    Gauss-Legendre (panels no wider than the trapezoid step there, 8 points each: exact to
    rounding for the smooth density, and blind to the cut's hard ends), then Lanczos in x.
    A range with no mass above the e^-40 tails is an InvalidParameterError."""
    if nodes < 1:
        raise InvalidParameterError("nodes", nodes, "must be >= 1")
    if not 0.0 <= low < high <= 1.0:
        raise InvalidParameterError("low", (low, high), "must satisfy 0 <= low < high <= 1")
    grid = _LogitGrid.of(prior)
    with np.errstate(divide="ignore"):
        start = max(grid.low, float(special.logit(low)))
        stop = min(grid.high, float(special.logit(high)))
    if not start < stop:
        raise InvalidParameterError("low", (low, high), "holds no mass of the distribution")
    panels = max(math.ceil((stop - start) / grid.step), math.ceil(nodes / 2))
    x, w = legendre.leggauss(8)
    edges = np.linspace(start, stop, panels + 1)
    half = (edges[1:] - edges[:-1])[:, None] / 2
    u = ((edges[1:] + edges[:-1])[:, None] / 2 + half * x).ravel()
    log_density = grid.log_density(u)
    if not np.max(log_density) > -_TAIL_LOG:  # inside the grid, but all of it in a tail
        raise InvalidParameterError("low", (low, high), "holds no mass of the distribution")
    weights = (half * w).ravel() * np.exp(log_density)
    points = special.expit(u)
    centre = float(np.sum(weights * points) / np.sum(weights))
    spread = math.sqrt(float(np.sum(weights * (points - centre) ** 2) / np.sum(weights)))
    spread = spread if spread > 0.0 else 1.0
    diagonal, off = _lanczos((points - centre) / spread, weights, nodes)
    return JacobiMatrix(diagonal=diagonal, off=off, shift=centre, scale=spread)


def discretised_points(prior: BetaPrior) -> int:
    """The most points `truncated_beta_jacobi` discretises `prior` on (a range that is its
    whole support; `logit_beta_jacobi` takes an eighth of them): what a Jacobi matrix of it
    costs, a Lanczos step per node and point, for callers that bound their work."""
    grid = _LogitGrid.of(prior)
    return 8 * math.ceil((grid.high - grid.low) / grid.step)


@dataclass(frozen=True, slots=True)
class _LogitGrid:
    """Where and how finely the density of U = logit X, X ~ Beta(a, b), is discretised.

    The range reaches out to where the density falls e^-40 below its peak. The step h makes
    the trapezoid rule's error, which by Poisson summation is the characteristic function
    E[e^(i w U)] = Gamma(a + i w) Gamma(b - i w) / (Gamma(a) Gamma(b)) at w = 2 pi / h, fall
    below e^-40 too: |Gamma(a + i w)| decays like e^(-w^2 / 2a) for w << a but only like
    e^(-pi w / 2) beyond, so a thin posterior (a of a few) needs h near 0.25 whatever its
    width, and a narrow one h near 0.7 s, s = (1/a + 1/b)^(1/2) the curvature scale at the
    mode log(a/b)."""

    a: float
    b: float
    mode: float
    scale: float
    low: float
    high: float
    step: float

    @classmethod
    @functools.lru_cache(maxsize=4096)
    def of(cls, prior: BetaPrior) -> _LogitGrid:
        """The grid of `prior` (memoised: a quote asks for each posterior's several times, to
        bound its work and to make its rules, and its characteristic function costs tens of
        microseconds; 4,096 grids of seven floats at most)."""
        a, b = prior.a, prior.b
        mode = math.log(a / b)
        scale = math.sqrt(1 / a + 1 / b)
        softplus_mode = _softplus(mode)

        def log_density(u: float) -> float:
            return a * (u - mode) - (a + b) * (_softplus(u) - softplus_mode)

        low = mode - max(9 * scale, 45 / a)
        high = mode + max(9 * scale, 45 / b)
        while log_density(low) > -_TAIL_LOG:
            low -= high - low
        while log_density(high) > -_TAIL_LOG:
            high += high - low
        # The first w on a geometric ladder where log |E[e^(i w U)]| <= -40.
        ladder = (2.0 / scale) * 2.0 ** (np.arange(64) / 4)
        log_cf = (special.loggamma(a + 1j * ladder) + special.loggamma(b - 1j * ladder)).real - (
            special.gammaln(a) + special.gammaln(b)
        )
        below = np.flatnonzero(log_cf <= -_TAIL_LOG)
        frequency = float(ladder[below[0]] if below.size else ladder[-1])
        return cls(a, b, mode, scale, low, high, 2 * math.pi / frequency)

    def log_density(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """log of U's density relative to its value at the mode."""
        a, b = self.a, self.b
        relative: NDArray[np.float64] = a * (u - self.mode) - (a + b) * (
            np.logaddexp(0.0, u) - np.logaddexp(0.0, self.mode)
        )
        return relative


def _softplus(u: float) -> float:
    """log(1 + e^u) of a float, without overflow."""
    return u + math.log1p(math.exp(-u)) if u > 0.0 else math.log1p(math.exp(u))


#: Lanczos's breakdown: a residual below this share of the largest |x| is rounding, not a
#: further orthogonal direction of the measure.
_BREAKDOWN = 1e-12


def _lanczos(
    x: NDArray[np.float64], w: NDArray[np.float64], nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Jacobi matrix (diagonal, off-diagonal) of the discrete measure sum_i w_i delta(x_i)
    (normalised) up to `nodes`: Lanczos on diag(x) from sqrt(w / sum w), with full
    reorthogonalisation (Gram-Schmidt twice), which keeps it stable for nodes << points
    (compiled: `models._kernels.lanczos`).

    A measure with fewer points of weight than `nodes` (a truncated range at the far tail of
    its density, where the weights underflow to 0 but for a few) has no more orthogonal
    polynomials than it has points: the recurrence breaks down (its next off-diagonal is 0 to
    rounding), and the matrix ends there, its Gauss rule exact for the measure."""
    diagonal, off = np.empty(nodes), np.empty(max(nodes - 1, 0))
    breakdown = _BREAKDOWN * float(np.max(np.abs(x)))
    made = lanczos(
        np.ascontiguousarray(x, dtype=np.float64),
        np.ascontiguousarray(w, dtype=np.float64),
        breakdown,
        diagonal,
        off,
    )
    return diagonal[:made], off[: made - 1]


def logit_beta_quadrature(
    prior: BetaPrior, nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss nodes u_i and weights (summing to 1) for E[f(logit X)], X ~ Beta(a, b): exact
    for polynomials in u of degree 2 nodes - 1, to the grid's accuracy (`logit_beta_jacobi`).
    For an f smooth in the log-odds but not in X it converges geometrically where Gauss-Jacobi
    in X does not: h0 grows like 1 / p3 as p3 -> 0, a pole at the end of X's support, which
    Gauss-Jacobi in X approaches only algebraically (docs/model.md, section 10)."""
    return logit_beta_jacobi(prior, nodes).rule()
