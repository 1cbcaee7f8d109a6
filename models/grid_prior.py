"""A nonparametric fleet prior over a grid of (alpha, beta) (docs/model.md, section 10).

The grid is a tensor over (logit gamma, logit theta), gamma = alpha + beta and
theta = alpha / gamma: every point is a feasible chain (alpha + beta < 1), and a vehicle's
likelihood of rows 1..D, gamma^(A+B+M) (1 - gamma)^N theta^A (1 - theta)^B, is a product of
a function of each axis, so its log on the grid is an outer sum computed once per vehicle;
in log-odds a binomial likelihood is near-Gaussian with a width that varies little over
the range, so equal steps suit it. The weights are either the Kiefer-Wolfowitz NPMLE
(`models.npmle`: atoms) or Efron's penalised log-spline (`models.log_spline`: a smooth
density, defined off the grid too). p3 and p0 keep their Beta priors (fitted by
`fit_beta_binomial` as today). A grid prior still answers gamma and theta as Betas: the
ones with its means and variances, whose concentration is Buhlmann's k.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import special

from models.chain import chain_log_ratios
from models.credibility import BetaPrior, PartCounts, fit_beta_binomial
from models.errors import InvalidParameterError
from models.exit import log_ruin_sum
from models.log_spline import FactoredUnits, LogSpline, fit_log_spline
from models.npmle import fit_npmle
from models.states import StateSpace

#: Points per axis by default (44^2 = 1,936 grid points).
POINTS_PER_AXIS = 44
#: How far the grid reaches past the most extreme vehicle, in logit units.
_PAD = 0.5
#: The box is never wider than logit^-1(+-_LOGIT_BOUND).
_LOGIT_BOUND = 12.0


def binomial_log_likelihood(
    axis: NDArray[np.float64], counts: NDArray[np.int64]
) -> NDArray[np.float64]:
    """k log p + (n - k) log(1 - p) at p = expit(axis), one row per unit of (k, n) pairs."""
    k, n = counts[:, :1].astype(np.float64), counts[:, 1:].astype(np.float64)
    log_p, log_q = -np.logaddexp(0.0, -axis), -np.logaddexp(0.0, axis)
    values: NDArray[np.float64] = k * log_p[None, :] + (n - k) * log_q[None, :]
    return values


@dataclass(frozen=True, slots=True)
class ParameterGrid:
    """The tensor grid over (logit gamma, logit theta) and log S of rows 1..D at each point
    (`models.exit.log_ruin_sum`: the part of h0 that depends on alpha and beta alone)."""

    space: StateSpace
    logit_gamma: NDArray[np.float64]
    logit_theta: NDArray[np.float64]
    log_s: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("logit_gamma", "logit_theta"):
            axis = getattr(self, name)
            if axis.ndim != 1 or axis.size < 2 or not np.all(np.diff(axis) > 0):
                raise InvalidParameterError(name, axis.shape, "must be an increasing 1-D axis")
        object.__setattr__(self, "log_s", self.log_s_at(self.logit_gamma, self.logit_theta))

    @classmethod
    def covering(
        cls, space: StateSpace, data: Sequence[PartCounts], *, points: int = POINTS_PER_AXIS
    ) -> ParameterGrid:
        """The grid over the box of every vehicle's (logit gamma, logit theta) estimate
        ((k + 1/2) / (n + 1), finite for any counts), padded by half a logit unit."""
        if points < 2 or points * points > 2_500:
            raise InvalidParameterError("points", points, "must lie in 2..50 (per axis)")
        axes = []
        for name in ("gamma", "theta"):
            counts = np.array([d.part(name) for d in data], dtype=np.float64).reshape(-1, 2)
            seen = counts[counts[:, 1] > 0]
            if seen.shape[0] == 0:
                raise InvalidParameterError(name, 0, "no vehicle has data for it")
            logits = special.logit((seen[:, 0] + 0.5) / (seen[:, 1] + 1.0))
            low = max(float(logits.min()) - _PAD, -_LOGIT_BOUND)
            high = min(float(logits.max()) + _PAD, _LOGIT_BOUND)
            axes.append(np.linspace(low, high, points))
        return cls(space=space, logit_gamma=axes[0], logit_theta=axes[1])

    @property
    def gamma(self) -> NDArray[np.float64]:
        """gamma at each point (len(logit_gamma) x len(logit_theta))."""
        values: NDArray[np.float64] = np.broadcast_to(
            special.expit(self.logit_gamma)[:, None], self.log_s.shape
        )
        return values

    @property
    def theta(self) -> NDArray[np.float64]:
        """theta at each point (len(logit_gamma) x len(logit_theta))."""
        values: NDArray[np.float64] = np.broadcast_to(
            special.expit(self.logit_theta)[None, :], self.log_s.shape
        )
        return values

    def log_s_at(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """log S on the tensor of the axes u (logit gamma) and v (logit theta)."""
        gamma = special.expit(u)[:, None]
        theta = special.expit(v)[None, :]
        return log_ruin_sum(chain_log_ratios(self.space, gamma * theta, gamma * (1.0 - theta)))

    def log_likelihoods(self, data: Sequence[PartCounts]) -> NDArray[np.float64]:
        """Each vehicle's log-likelihood of rows 1..D at each point (n x |u| x |v|), up to
        a constant of its counts."""
        gamma = np.array([d.gamma for d in data], dtype=np.int64).reshape(-1, 2)
        theta = np.array([d.theta for d in data], dtype=np.int64).reshape(-1, 2)
        along_gamma = binomial_log_likelihood(self.logit_gamma, gamma)
        along_theta = binomial_log_likelihood(self.logit_theta, theta)
        values: NDArray[np.float64] = along_gamma[:, :, None] + along_theta[:, None, :]
        return values


@dataclass(frozen=True, slots=True)
class GridPrior:
    """A fleet prior: weights over the (alpha, beta) grid, with Beta priors of p3 and p0."""

    grid: ParameterGrid
    weights: NDArray[np.float64]
    """Prior mass at each grid point (|u| x |v|, summing to 1)."""
    kind: Literal["npmle", "smooth"]
    p3: BetaPrior
    p0: BetaPrior
    spline: LogSpline | None = None
    """The smooth prior's log-density off the grid; None for the NPMLE (atoms)."""
    gap: float = 0.0
    """The NPMLE's optimality gap (0 for the smooth prior, which is no NPMLE)."""

    def moments(self, part: Literal["gamma", "theta"]) -> tuple[float, float]:
        """The prior mean m and variance v of gamma or theta."""
        values = self.grid.gamma if part == "gamma" else self.grid.theta
        mean = float(np.sum(self.weights * values))
        return mean, float(np.sum(self.weights * (values - mean) ** 2))

    def buhlmann_k(self, part: Literal["gamma", "theta"]) -> float:
        """k = (m (1 - m) - v) / v: the expected binomial variance over the variance of the
        means, so that Z = n / (n + k) (a + b for a Beta prior)."""
        mean, variance = self.moments(part)
        if variance <= 0.0:
            return math.inf
        return (mean * (1.0 - mean) - variance) / variance

    def moment_beta(self, part: Literal["gamma", "theta"]) -> BetaPrior:
        """The Beta with the prior's mean and variance of `part` (concentration k)."""
        mean, _ = self.moments(part)
        k = self.buhlmann_k(part)
        return BetaPrior(mean * k, (1.0 - mean) * k)


def fit_grid_prior(
    space: StateSpace,
    data: Sequence[PartCounts],
    *,
    kind: Literal["npmle", "smooth"],
    points: int = POINTS_PER_AXIS,
    gap: float = 1e-8,
) -> GridPrior:
    """The fleet's grid prior: the grid covering its vehicles, the weights fitted to their
    likelihoods (the NPMLE to `gap`, or the penalised log-spline), p3 and p0 by
    `fit_beta_binomial`."""
    if kind not in ("npmle", "smooth"):
        raise InvalidParameterError("kind", kind, "must be 'npmle' or 'smooth'")
    grid = ParameterGrid.covering(space, data, points=points)
    p3, p0 = (
        fit_beta_binomial(pairs[:, 0], pairs[:, 1]).prior
        for pairs in (
            np.array([d.part(name) for d in data], dtype=np.int64).reshape(-1, 2)
            for name in ("p3", "p0")
        )
    )
    shape = grid.log_s.shape
    if kind == "npmle":
        log_lik = grid.log_likelihoods(data)
        flat = log_lik.reshape(log_lik.shape[0], -1)
        likelihoods = np.exp(flat - flat.max(axis=1, keepdims=True))
        fit = fit_npmle(likelihoods, gap=gap)
        return GridPrior(
            grid=grid, weights=fit.weights.reshape(shape), kind=kind, gap=fit.gap, p3=p3, p0=p0
        )
    spline = fit_log_spline(grid.logit_gamma, grid.logit_theta, factored_units(grid, data))
    weights = special.softmax(spline.log_density(grid.logit_gamma, grid.logit_theta).ravel())
    return GridPrior(
        grid=grid, weights=weights.reshape(shape), kind=kind, spline=spline, p3=p3, p0=p0
    )


def factored_units(grid: ParameterGrid, data: Sequence[PartCounts]) -> FactoredUnits:
    """The vehicles' likelihoods on the grid as factors along each axis (each scaled to a
    largest value of 1), vehicles with the same gamma and theta counts pooled into one unit
    (their likelihoods are the same)."""
    pairs = np.array([d.gamma + d.theta for d in data], dtype=np.int64).reshape(-1, 4)
    unique, multiplicity = np.unique(pairs, axis=0, return_counts=True)
    factors = []
    for axis, columns in ((grid.logit_gamma, unique[:, :2]), (grid.logit_theta, unique[:, 2:])):
        log_lik = binomial_log_likelihood(axis, columns)
        factors.append(np.exp(log_lik - log_lik.max(axis=1, keepdims=True)))
    return FactoredUnits(factors[0], factors[1], multiplicity.astype(np.float64))
