"""Credibility: Beta priors, conjugate posteriors and the empirical-Bayes fleet prior
(docs/model.md, section 10).

With gamma = alpha + beta and theta = alpha / gamma, the counts of `models.fitting` (A errors, B
delays, M moves out of c, N intended moves) give a likelihood of rows 1..D that factorises into
binomial kernels,

    gamma^(A+B+M) (1 - gamma)^N  x  theta^A (1 - theta)^B,

(row c's 2^-M is a constant), and p3 and p0 (without densities) are binomial proportions too.
Each part therefore has a conjugate Beta prior, and with `successes` k out of `trials` n

    Beta(a, b)  ->  Beta(a + k, b + n - k),                  Z = n / (n + a + b),

Z being Buhlmann's credibility factor of the beta-binomial: the posterior mean is
Z k / n + (1 - Z) a / (a + b), the data's share of the estimate.

The fleet prior of a part is fitted by empirical Bayes: (a, b) maximise the beta-binomial
marginal likelihood over the units (vehicles) with data for it,

    log L(a, b) = sum_i  log C(n_i, k_i) + ln B(k_i + a, n_i - k_i + b) - ln B(a, b),

over the mean mu = a / (a + b) and the concentration s = a + b, with the score in closed form
(digamma). A fleet whose units are all alike has its optimum at s -> infinity: s is capped at
`MAX_CONCENTRATION` and the fit says so (`capped`). `PartCounts` reads each part's (k, n) off
a vehicle's counts; `FleetPrior` holds the four priors and updates them; `fit_fleet_prior`
fits them to a fleet.

Integrals over a posterior (`models.posterior`) take Gauss rules of a Beta part from its
Jacobi matrix (`JacobiMatrix`: one matrix serves a rule and the one with half its nodes):
Gauss-Jacobi in the probability (`beta_jacobi`, `beta_quadrature`) for gamma and theta, in
which h0 is a ratio of polynomials; Gauss in the log-odds (`logit_beta_jacobi`,
`logit_beta_quadrature`) for p3 and p0, since h0 has a pole at p3 = 0 but is a sigmoid in
logit p3; and Gauss on a truncated range (`truncated_beta_jacobi`) for the two sides of an
override's cut.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.polynomial import legendre
from numpy.typing import ArrayLike, NDArray
from scipy import integrate, optimize, special
from scipy.linalg import lapack

from models.counts import TransitionCounts
from models.errors import InvalidParameterError
from models.fitting import classify_trips

#: The largest prior concentration a + b an empirical-Bayes fit returns (docs/model.md, section 10).
MAX_CONCENTRATION = 1e6
#: The fewest units with data an empirical-Bayes fit of a part accepts (docs/model.md,
#: section 10).
MIN_UNITS = 20
#: The prior mean is kept inside logit^-1(+-_LOGIT_BOUND): a part never seen in the fleet has
#: its MLE at mean 0, which is a boundary, not a Beta.
_LOGIT_BOUND = 25.0


@dataclass(frozen=True, slots=True)
class BetaPrior:
    """A Beta(a, b) distribution of a probability: a part's prior, or its posterior."""

    a: float
    b: float

    def __post_init__(self) -> None:
        for name in ("a", "b"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidParameterError(name, value, "must be a finite number > 0")

    @property
    def mean(self) -> float:
        return self.a / (self.a + self.b)

    @property
    def concentration(self) -> float:
        """a + b: how many observations the prior is worth."""
        return self.a + self.b

    def posterior(self, successes: int, trials: int) -> BetaPrior:
        """The conjugate update by `successes` out of `trials`."""
        _check_counts(successes, trials)
        return BetaPrior(self.a + successes, self.b + trials - successes)

    def credibility(self, trials: int) -> float:
        """Z = n / (n + a + b): the weight of `trials` observations against the prior."""
        _check_counts(0, trials)
        return trials / (trials + self.concentration)


def _check_counts(successes: int, trials: int) -> None:
    if trials < 0:
        raise InvalidParameterError("trials", trials, "must be >= 0")
    if not 0 <= successes <= trials:
        raise InvalidParameterError("successes", successes, f"must lie in 0..trials ({trials})")


@dataclass(frozen=True, slots=True)
class BetaBinomialFit:
    """An empirical-Bayes prior and how it was fitted."""

    prior: BetaPrior
    #: The beta-binomial marginal log-likelihood at the fit (binomial coefficients included).
    log_likelihood: float
    #: Units (vehicles) that had data for the part.
    n_units: int
    #: True when the concentration ran to MAX_CONCENTRATION: the units look alike, and the
    #: prior is as narrow as the cap allows.
    capped: bool


def beta_binomial_log_likelihood(
    successes: ArrayLike, trials: ArrayLike, a: float, b: float
) -> float:
    """sum_i log P(k_i | n_i, a, b) of the beta-binomial (binomial coefficients included)."""
    k, n = _units(successes, trials)
    return float(
        np.sum(
            special.gammaln(n + 1)
            - special.gammaln(k + 1)
            - special.gammaln(n - k + 1)
            + special.betaln(k + a, n - k + b)
            - special.betaln(a, b)
        )
    )


def _units(
    successes: ArrayLike, trials: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    k = np.asarray(successes, dtype=np.float64)
    n = np.asarray(trials, dtype=np.float64)
    if k.ndim != 1 or k.shape != n.shape:
        raise InvalidParameterError(
            "successes", k.shape, f"must be one count per unit, as trials ({n.shape})"
        )
    if not (np.all(np.isfinite(n)) and np.all(n >= 0) and np.all((k >= 0) & (k <= n))):
        raise InvalidParameterError("successes", "...", "must lie in 0..trials for every unit")
    return k, n


def fit_beta_binomial(
    successes: ArrayLike,
    trials: ArrayLike,
    *,
    min_units: int = MIN_UNITS,
    max_concentration: float = MAX_CONCENTRATION,
) -> BetaBinomialFit:
    """The Beta(a, b) maximising the beta-binomial marginal likelihood of the units' counts.

    Units with no trials carry no information and are left out; fewer than `min_units` left
    is an InvalidParameterError. The search runs over (logit mu, log s), started from the
    method of moments, with the closed-form score."""
    k, n = _units(successes, trials)
    seen = n > 0
    k, n = k[seen], n[seen]
    if k.size < min_units:
        raise InvalidParameterError(
            "successes", int(k.size), f"a fleet prior needs at least {min_units} units with data"
        )
    log_cap = math.log(max_concentration)

    def negative(params: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        mu, s = special.expit(params[0]), math.exp(params[1])
        a, b = mu * s, (1 - mu) * s
        value = np.sum(special.betaln(k + a, n - k + b)) - k.size * special.betaln(a, b)
        common = special.digamma(a + b) - special.digamma(n + a + b)
        score_a = np.sum(special.digamma(k + a) - special.digamma(a) + common)
        score_b = np.sum(special.digamma(n - k + b) - special.digamma(b) + common)
        d_logit = s * mu * (1 - mu) * (score_a - score_b)
        d_log_s = a * score_a + b * score_b
        return -float(value), -np.array([d_logit, d_log_s])

    start = _moments_start(k, n, log_cap)
    result = optimize.minimize(
        negative,
        start,
        jac=True,
        method="L-BFGS-B",
        bounds=[(-_LOGIT_BOUND, _LOGIT_BOUND), (math.log(1e-6), log_cap)],
    )
    mu, s = float(special.expit(result.x[0])), float(math.exp(result.x[1]))
    prior = BetaPrior(mu * s, (1 - mu) * s)
    return BetaBinomialFit(
        prior=prior,
        log_likelihood=beta_binomial_log_likelihood(k, n, prior.a, prior.b),
        n_units=int(k.size),
        capped=bool(result.x[1] >= log_cap - 1e-6),
    )


def _moments_start(
    k: NDArray[np.float64], n: NDArray[np.float64], log_cap: float
) -> NDArray[np.float64]:
    """(logit mu, log s) from the pooled mean and the spread of the units' proportions."""
    mu = float(np.clip(k.sum() / n.sum(), 1e-6, 1 - 1e-6))
    p = k / n
    spread = float(np.var(p))
    within = mu * (1 - mu) * float(np.mean(1 / n))  # the binomial part of the spread
    between = spread - within
    s = mu * (1 - mu) / between - 1 if between > 0 else math.exp(log_cap)
    s = min(max(s, 1e-3), math.exp(log_cap))
    return np.array([special.logit(mu), math.log(s)])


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
    weights = (half * w).ravel() * np.exp(grid.log_density(u))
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
    def of(cls, prior: BetaPrior) -> _LogitGrid:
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


def _lanczos(
    x: NDArray[np.float64], w: NDArray[np.float64], nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The Jacobi matrix (diagonal, off-diagonal) of the discrete measure sum_i w_i delta(x_i)
    (normalised) up to `nodes`: Lanczos on diag(x) from sqrt(w / sum w), with full
    reorthogonalisation (Gram-Schmidt twice), which keeps it stable for nodes << points. The
    products are einsum's, not BLAS's: on these shapes (a few dozen rows of thousands of
    points) OpenBLAS's threads cost a busy two-core machine 10 to 60 times the work."""
    basis = np.zeros((nodes, x.size))
    basis[0] = np.sqrt(w / w.sum())
    diagonal, off = np.empty(nodes), np.empty(nodes - 1)
    for k in range(nodes):
        vector = x * basis[k]
        diagonal[k] = np.einsum("p,p->", vector, basis[k])
        if k == nodes - 1:
            break
        made = basis[: k + 1]
        for _ in range(2):
            vector -= np.einsum("k,kp->p", np.einsum("kp,p->k", made, vector), made)
        off[k] = math.sqrt(np.einsum("p,p->", vector, vector))
        basis[k + 1] = vector / off[k]
    return diagonal, off


def logit_beta_quadrature(
    prior: BetaPrior, nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss nodes u_i and weights (summing to 1) for E[f(logit X)], X ~ Beta(a, b): exact
    for polynomials in u of degree 2 nodes - 1, to the grid's accuracy (`logit_beta_jacobi`).
    For an f smooth in the log-odds but not in X it converges geometrically where Gauss-Jacobi
    in X does not: h0 grows like 1 / p3 as p3 -> 0, a pole at the end of X's support, which
    Gauss-Jacobi in X approaches only algebraically (2% off with 8 nodes for Beta(3, 1000);
    this rule, 2e-7)."""
    return logit_beta_jacobi(prior, nodes).rule()


#: How far below its peak (in log) a density's tail is cut off by `logit_beta_jacobi`.
_TAIL_LOG = 40.0


#: The parts of a profile that have a Beta prior (docs/model.md, section 10), in the order
#: they are reported.
PARTS = ("gamma", "theta", "p3", "p0")


def trip_part_counts(matrices: NDArray[np.int64], conflict_state: int) -> NDArray[np.int64]:
    """Each part's (successes, trials) in each of m trips, from their (D+3) x (D+3) counts
    stacked as m x (D+3) x (D+3): an m x 4 x 2 array, the parts in `PARTS` order (what
    `PartCounts` says of one vehicle's counts)."""
    stack = np.asarray(matrices, dtype=np.int64)
    A, B, M, N = classify_trips(stack, conflict_state).T
    row0 = stack[:, 0, :]
    parts = np.empty((stack.shape[0], len(PARTS), 2), dtype=np.int64)
    parts[:, 0, 0] = A + B + M
    parts[:, 0, 1] = parts[:, 0, 0] + N
    parts[:, 1, 0] = A
    parts[:, 1, 1] = A + B
    parts[:, 2, 0] = row0[:, -1]  # trip ends: the terminal state is the last
    parts[:, 2, 1] = row0.sum(axis=-1)
    parts[:, 3, 0] = row0[:, 0]
    parts[:, 3, 1] = parts[:, 2, 1] - parts[:, 2, 0]
    return parts


@dataclass(frozen=True, slots=True)
class PartCounts:
    """A vehicle's data as (successes, trials) of each part's binomial kernel:
    gamma (A+B+M of A+B+M+N), theta (A of A+B), p3 (trip ends of all moves out of state 0)
    and p0 (stays in state 0 of its frames that do not end the trip)."""

    gamma: tuple[int, int]
    theta: tuple[int, int]
    p3: tuple[int, int]
    p0: tuple[int, int]

    @classmethod
    def of(cls, counts: TransitionCounts) -> PartCounts:
        # The matrix's row 0 holds the state-0 observations' stays and moves (a
        # TransitionCounts invariant).
        parts = trip_part_counts(counts.matrix[np.newaxis], counts.space.conflict_state)[0]
        gamma, theta, p3, p0 = ((int(k), int(n)) for k, n in parts.tolist())
        return cls(gamma=gamma, theta=theta, p3=p3, p0=p0)

    def part(self, name: str) -> tuple[int, int]:
        found: tuple[int, int] = getattr(self, name)
        return found


@dataclass(frozen=True, slots=True)
class FleetPrior:
    """A Beta prior for each part: fitted to a fleet, or set by hand."""

    gamma: BetaPrior
    theta: BetaPrior
    p3: BetaPrior
    p0: BetaPrior

    def part(self, name: str) -> BetaPrior:
        found: BetaPrior = getattr(self, name)
        return found

    def posterior(self, counts: TransitionCounts) -> VehiclePosterior:
        """Each part's conjugate posterior given a vehicle's counts, and its Z."""
        data = PartCounts.of(counts)
        posteriors = {name: self.part(name).posterior(*data.part(name)) for name in PARTS}
        return VehiclePosterior(
            **posteriors,
            credibility={name: self.part(name).credibility(data.part(name)[1]) for name in PARTS},
        )


@dataclass(frozen=True, slots=True)
class VehiclePosterior:
    """A vehicle's posterior for each part, and each part's credibility factor Z."""

    gamma: BetaPrior
    theta: BetaPrior
    p3: BetaPrior
    p0: BetaPrior
    credibility: dict[str, float]


@dataclass(frozen=True, slots=True)
class FleetPriorFit:
    """An empirical-Bayes fleet prior and each part's fit (its likelihood, units, cap)."""

    prior: FleetPrior
    fits: dict[str, BetaBinomialFit]


def fit_fleet_prior(
    fleet: Sequence[TransitionCounts], *, min_units: int = MIN_UNITS
) -> FleetPriorFit:
    """The empirical-Bayes prior of a fleet: each part fitted by `fit_beta_binomial`
    to the vehicles with data for it. A part with fewer than `min_units` such vehicles is an
    InvalidParameterError naming it."""
    data = [PartCounts.of(counts) for counts in fleet]
    fits: dict[str, BetaBinomialFit] = {}
    for name in PARTS:
        pairs = np.array([d.part(name) for d in data], dtype=np.int64).reshape(-1, 2)
        k, n = pairs[:, 0], pairs[:, 1]
        try:
            fits[name] = fit_beta_binomial(k, n, min_units=min_units)
        except InvalidParameterError as exc:
            raise InvalidParameterError(name, exc.value, exc.reason) from exc
    prior = FleetPrior(**{name: fit.prior for name, fit in fits.items()})
    return FleetPriorFit(prior=prior, fits=fits)


def product_median(first: BetaPrior, second: BetaPrior) -> float:
    """The median of X Y for independent X ~ `first`, Y ~ `second`: e.g. alpha = gamma theta
    under a prior. Its CDF is P(X Y <= z) = E_X[I_Y(min(z / X, 1))] with I_Y the Beta CDF of Y;
    the expectation is integrated by adaptive quadrature (its integrand has a kink at X = z,
    which a Gauss rule would not resolve) and the median is its root, found by Brent's
    method to a relative 1e-12."""

    log_norm = float(special.betaln(first.a, first.b))

    def integrand(x: float, z: float) -> float:
        if x >= 1.0:
            return 0.0  # a point of no measure (a node rounded onto 1 when z is within 1e-16)
        log_pdf = (first.a - 1) * math.log(x) + (first.b - 1) * math.log1p(-x) - log_norm
        return math.exp(log_pdf) * float(special.betainc(second.a, second.b, z / x))

    def cdf(z: float) -> float:
        below = float(special.betainc(first.a, first.b, z))  # X <= z: X Y <= z for sure
        above, _ = integrate.quad(
            integrand, z, 1.0, args=(z,), limit=200, epsabs=1e-13, epsrel=1e-11
        )
        return below + above

    return float(optimize.brentq(lambda z: cdf(z) - 0.5, 1e-300, 1.0, xtol=1e-300, rtol=1e-12))
