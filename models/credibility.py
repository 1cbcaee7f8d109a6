"""Credibility: Beta priors, conjugate posteriors and the empirical-Bayes fleet prior (SPEC 9).

With gamma = alpha + beta and theta = alpha / gamma, SPEC 5's counts give a likelihood of rows
1..D that factorises into binomial kernels,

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

The quote's frequency basis is E[h0] under the posterior (the Bayes premium under squared
loss). h0 grows like alpha^(D-c), so its posterior is heavy-tailed and plain Monte Carlo
wanders; `posterior_mean_h0` integrates it over (gamma, theta) by a tensor Gauss-Jacobi rule
(`beta_quadrature`) on the closed-form h0 of the whole grid at once, and reports the rule's
relative error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import integrate, linalg, optimize, special

from models.chain import chain_bands, row0_probabilities
from models.counts import TransitionCounts
from models.errors import InvalidParameterError
from models.exit import exit_probabilities_from_zero
from models.fitting import classify_transitions
from models.states import StateSpace

#: The largest prior concentration a + b an empirical-Bayes fit returns (SPEC 9).
MAX_CONCENTRATION = 1e6
#: The fewest units with data an empirical-Bayes fit of a part accepts (SPEC 9's default).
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


def beta_quadrature(
    prior: BetaPrior, nodes: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Gauss-Jacobi nodes and weights (summing to 1) for E[f(X)], X ~ Beta(a, b): exact for
    polynomials of degree 2 nodes - 1. Golub-Welsch on the Jacobi recurrence, written out
    here because scipy's `roots_jacobi` overflows its scale beyond a + b of a few thousand,
    which a posterior on many frames reaches; the weights come out normalised directly."""
    if nodes < 1:
        raise InvalidParameterError("nodes", nodes, "must be >= 1")
    # Jacobi weight (1 - t)^p (1 + t)^q on [-1, 1] with x = (1 + t) / 2.
    p, q = prior.b - 1.0, prior.a - 1.0
    k = np.arange(nodes, dtype=np.float64)
    s = 2 * k + p + q
    with np.errstate(divide="ignore", invalid="ignore"):
        diagonal = np.where(s == 0, (q - p) / (p + q + 2), (q * q - p * p) / (s * (s + 2)))
    j = k[1:]
    s = 2 * j + p + q
    # (j + p + q) / (s - 1) is 1 at j = 1 (removable where p + q = -1, as for Beta(1/2, 1/2)).
    ratio = np.ones_like(j)
    ratio[1:] = (j[1:] + p + q) / (s[1:] - 1)
    off = np.sqrt(4 * j * (j + p) * (j + q) * ratio / (s * s * (s + 1)))
    t, vectors = linalg.eigh_tridiagonal(diagonal, off)
    weights = vectors[0] ** 2
    return (1 + t) / 2, weights / weights.sum()


@dataclass(frozen=True, slots=True)
class PosteriorMeanH0:
    """E[h0] over a posterior of (gamma, theta), and how exactly it was computed."""

    #: E[h0], the accident probability per trip averaged over the parameters' posterior.
    value: float
    #: |Q(n) - Q(n/2)| / Q(n): the change from the rule with half the nodes, an upper bound
    #: on the relative error of `value` (Gauss rules converge fast in n).
    relative_error: float
    #: Nodes per dimension of the tensor rule.
    nodes: int


def posterior_mean_h0(
    space: StateSpace,
    gamma: BetaPrior,
    theta: BetaPrior,
    *,
    p0: float,
    p3: float,
    nodes: int = 48,
) -> PosteriorMeanH0:
    """E[h0] = E[h0(alpha = gamma theta, beta = gamma (1 - theta))] for independent Beta
    posteriors of gamma and theta (SPEC 9), p0 and p3 fixed, by a tensor Gauss-Jacobi rule:
    h0 is smooth in (gamma, theta) (a ratio of polynomials of degree about D), so the rule
    converges fast even where h0's posterior is heavy-tailed (it grows like alpha^(D-c)),
    where plain Monte Carlo wanders. One vectorised closed-form h0 over the grid, no solves."""
    if nodes < 2:
        raise InvalidParameterError("nodes", nodes, "must be >= 2")

    def rule(n: int) -> float:
        g, wg = beta_quadrature(gamma, n)
        t, wt = beta_quadrature(theta, n)
        alpha, beta = np.multiply.outer(g, t), np.multiply.outer(g, 1 - t)
        up, down, _ = chain_bands(space, alpha, beta, *row0_probabilities(p0, p3), p3)
        h0 = exit_probabilities_from_zero(up, down)
        return float(wg @ h0 @ wt)

    value = rule(nodes)
    coarse = rule(nodes // 2)
    error = abs(value - coarse) / value if value > 0 else 0.0
    return PosteriorMeanH0(value=value, relative_error=error, nodes=nodes)


#: The parts of a profile that have a Beta prior (SPEC 9), in the order they are reported.
PARTS = ("gamma", "theta", "p3", "p0")


@dataclass(frozen=True, slots=True)
class PartCounts:
    """A vehicle's data as (successes, trials) of each part's binomial kernel (SPEC 9):
    gamma (A+B+M of A+B+M+N), theta (A of A+B), p3 (trip ends of all moves out of state 0)
    and p0 (stays in state 0 of its frames that do not end the trip)."""

    gamma: tuple[int, int]
    theta: tuple[int, int]
    p3: tuple[int, int]
    p0: tuple[int, int]

    @classmethod
    def of(cls, counts: TransitionCounts) -> PartCounts:
        directions = classify_transitions(counts.matrix, counts.space.conflict_state)
        A, B, M, N = (
            directions.errors,
            directions.delays,
            directions.conflict_moves,
            directions.intended,
        )
        row0 = counts.matrix[0]
        stays, moves = counts.state0.total_stays, counts.state0.total_moves
        return cls(
            gamma=(A + B + M, A + B + M + N),
            theta=(A, A + B),
            p3=(int(row0[counts.space.terminal_state]), int(row0.sum())),
            p0=(stays, stays + moves),
        )

    def part(self, name: str) -> tuple[int, int]:
        found: tuple[int, int] = getattr(self, name)
        return found


@dataclass(frozen=True, slots=True)
class FleetPrior:
    """A Beta prior for each part (SPEC 9): fitted to a fleet, or set by hand."""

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
    """The empirical-Bayes prior of a fleet (SPEC 9): each part fitted by `fit_beta_binomial`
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
        log_pdf = (first.a - 1) * math.log(x) + (first.b - 1) * math.log1p(-x) - log_norm
        return math.exp(log_pdf) * float(special.betainc(second.a, second.b, z / x))

    def cdf(z: float) -> float:
        below = float(special.betainc(first.a, first.b, z))  # X <= z: X Y <= z for sure
        above, _ = integrate.quad(
            integrand, z, 1.0, args=(z,), limit=200, epsabs=1e-13, epsrel=1e-11
        )
        return below + above

    return float(optimize.brentq(lambda z: cdf(z) - 0.5, 1e-300, 1.0, xtol=1e-300, rtol=1e-12))
