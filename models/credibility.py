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
`MAX_CONCENTRATION` and the fit says so (`capped`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import integrate, optimize, special

from models.counts import TransitionCounts
from models.errors import InvalidParameterError
from models.fitting import classify_trips
from models.trip_correlation import INDEPENDENT, NO_TRIPS, PartCorrelation, TripTrials
from models.trip_effect import TripEffect

#: The largest prior concentration a + b an empirical-Bayes fit returns (docs/model.md, section 10).
MAX_CONCENTRATION = 1e6
#: The smallest concentration an empirical-Bayes fit considers.
MIN_CONCENTRATION = 1e-6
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

    def posterior(self, successes: float, trials: float) -> BetaPrior:
        """The conjugate update by `successes` out of `trials` (discounted trials are not
        whole: `models.trip_correlation`)."""
        _check_counts(successes, trials)
        return BetaPrior(self.a + successes, self.b + trials - successes)

    def credibility(self, trials: float) -> float:
        """Z = n / (n + a + b): the weight of `trials` observations against the prior."""
        _check_counts(0, trials)
        return trials / (trials + self.concentration)


def _check_counts(successes: float, trials: float) -> None:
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
    successes: ArrayLike,
    trials: ArrayLike,
    a: float | NDArray[np.float64],
    b: float | NDArray[np.float64],
    *,
    coefficients: bool = True,
) -> float:
    """sum_i log P(k_i | n_i, a_i, b_i) of the beta-binomial: one Beta(a, b) for all units, or
    one per unit (as `models.families` holds each unit's mean m_u fixed: a_u = s m_u,
    b_u = s (1 - m_u)). Without `coefficients` the binomial coefficients, a constant of the
    data, are left out."""
    k, n = _units(successes, trials)
    log_coefficients = (
        special.gammaln(n + 1) - special.gammaln(k + 1) - special.gammaln(n - k + 1)
        if coefficients
        else 0.0
    )
    return float(np.sum(log_coefficients + special.betaln(k + a, n - k + b) - special.betaln(a, b)))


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

    One Beta for all units: its mean and its concentration are fitted together, a search over
    (logit mu, log s) started from the method of moments, with the closed-form score.
    (`models.families.fit_per_state_strength` holds each unit's mean fixed and fits the
    concentration alone, a 1-D search of its own on the same likelihood.) Units with no trials
    carry no information and are left out; fewer than `min_units` left is an
    InvalidParameterError."""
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
        bounds=[(-_LOGIT_BOUND, _LOGIT_BOUND), (math.log(MIN_CONCENTRATION), log_cap)],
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
    """A Beta prior for each part, fitted to a fleet or set by hand, and the between-trip
    correlation its parts are priced with (none by default: `models.trip_correlation`)."""

    gamma: BetaPrior
    theta: BetaPrior
    p3: BetaPrior
    p0: BetaPrior
    correlation: Mapping[str, PartCorrelation] = field(default_factory=dict, hash=False)
    """Per part, rho and the fleet's trials per trip; a part not named has rho = 0."""

    @classmethod
    def of(
        cls,
        parts: Mapping[str, BetaPrior],
        correlation: Mapping[str, PartCorrelation] | None = None,
    ) -> FleetPrior:
        """The prior of each part in `PARTS` (by name) and its correlations (none: rho = 0)."""
        return cls(
            gamma=parts["gamma"],
            theta=parts["theta"],
            p3=parts["p3"],
            p0=parts["p0"],
            correlation=dict(correlation or {}),
        )

    def part(self, name: str) -> BetaPrior:
        found: BetaPrior = getattr(self, name)
        return found

    def part_correlation(self, name: str) -> PartCorrelation:
        return self.correlation.get(name, INDEPENDENT)

    def trip_effect(self) -> TripEffect | None:
        """How a vehicle's trips vary under this prior (from gamma's and theta's
        correlations: `models.trip_effect`); None where they do not."""
        effect = TripEffect(
            gamma_rho=self.part_correlation("gamma").rho,
            theta_rho=self.part_correlation("theta").rho,
        )
        return effect if effect.varies else None

    def posterior(
        self, counts: TransitionCounts, recorded: Mapping[str, TripTrials] | None = None
    ) -> VehiclePosterior:
        """Each part's conjugate posterior given a vehicle's counts, and its Z, the trials
        discounted for the between-trip correlation by the sizes of the vehicle's `recorded`
        trips (per part; trials not in them are taken to come in trips of the fleet's size)."""
        data = PartCounts.of(counts)
        effective = {
            name: self.part_correlation(name).effective_counts(
                *data.part(name), (recorded or {}).get(name, NO_TRIPS)
            )
            for name in PARTS
        }
        return VehiclePosterior(
            **{name: self.part(name).posterior(*effective[name]) for name in PARTS},
            credibility={name: self.part(name).credibility(effective[name][1]) for name in PARTS},
            effective_trials={name: effective[name][1] for name in PARTS},
        )


@dataclass(frozen=True, slots=True)
class VehiclePosterior:
    """A vehicle's posterior for each part, each part's credibility factor Z, and the
    trials it was updated by (discounted for a between-trip correlation; empty when not
    said)."""

    gamma: BetaPrior
    theta: BetaPrior
    p3: BetaPrior
    p0: BetaPrior
    credibility: dict[str, float]
    effective_trials: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class FleetPriorFit:
    """An empirical-Bayes fleet prior and each part's fit (its likelihood, units, cap)."""

    prior: FleetPrior
    fits: dict[str, BetaBinomialFit]


def fit_fleet_prior(
    fleet: Sequence[TransitionCounts],
    *,
    min_units: int = MIN_UNITS,
    correlation: Mapping[str, PartCorrelation] | None = None,
    recorded: Sequence[Mapping[str, TripTrials]] | None = None,
) -> FleetPriorFit:
    """The empirical-Bayes prior of a fleet: each part fitted by `fit_beta_binomial`
    to the vehicles with data for it, their counts discounted for the between-trip
    `correlation` by each vehicle's `recorded` trip sizes (one mapping per vehicle, in
    `fleet`'s order; none: no vehicle has recorded trips), as its posterior will be. A part
    with fewer than `min_units` such vehicles is an InvalidParameterError naming it."""
    correlation = dict(correlation or {})
    if recorded is not None and len(recorded) != len(fleet):
        raise InvalidParameterError(
            "recorded", len(recorded), f"must be one per vehicle ({len(fleet)})"
        )
    data = [PartCounts.of(counts) for counts in fleet]
    fits: dict[str, BetaBinomialFit] = {}
    for name in PARTS:
        part = correlation.get(name, INDEPENDENT)
        pairs = np.array(
            [
                part.effective_counts(
                    *d.part(name), NO_TRIPS if recorded is None else recorded[i].get(name, NO_TRIPS)
                )
                for i, d in enumerate(data)
            ],
            dtype=np.float64,
        ).reshape(-1, 2)
        k, n = pairs[:, 0], pairs[:, 1]
        try:
            fits[name] = fit_beta_binomial(k, n, min_units=min_units)
        except InvalidParameterError as exc:
            raise InvalidParameterError(name, exc.value, exc.reason) from exc
    prior = FleetPrior.of({name: fit.prior for name, fit in fits.items()}, correlation)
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
