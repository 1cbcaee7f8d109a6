"""A vehicle's h0 under a grid prior (docs/model.md, section 10): its posterior over the
(alpha, beta) grid, E[h0], that mean's grid error and its 90% band.

The posterior of (logit gamma, logit theta) is the prior reweighted by the vehicle's
likelihood; p3 and p0 keep their conjugate Beta posteriors and are integrated by Gauss rules
in their log-odds (`P3_NODES` x `P0_NODES`, as `models.posterior` does), so that with
c = logit p3 - log(1 - p0),

    E[h0] = sum_j post_j sum_r w_r expit(-(log S_j + c_r)),

log S_j of rows 1..D once per point (`ParameterGrid.log_s`). Under the NPMLE the posterior
sits on the prior's atoms and the sum is exact. Under the smooth prior the sum is a
quadrature of an integral over a density: on the prior's grid where the vehicle's likelihood
is wide, on a local grid centred on it (17 points over +-8 standard deviations of the
likelihood, the spline's log-density evaluated there) along an axis where the likelihood is
narrower than two grid cells. Both are refined `refinement` times along each axis over the
posterior's support (trapezoid weights); the refined sum is E[h0], its change from the
unrefined one the stated grid error. The band's 5% and 95% quantiles come from seeded draws
of the refined posterior and of p3's and p0's Betas.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

from models.credibility import BetaPrior, PartCounts
from models.errors import InvalidParameterError
from models.grid_prior import GridPrior, binomial_log_likelihood
from models.quadrature import logit_beta_jacobi

#: Gauss nodes in logit p3 and in logit p0.
P3_NODES = 8
P0_NODES = 6
#: Draws of the band.
BAND_DRAWS = 4000
#: A local axis spans the likelihood's mode +- this many of its standard deviations ...
_LOCAL_SPAN = 8.0
#: ... with this many points before refinement (one per standard deviation).
_LOCAL_POINTS = 17
#: Posterior mass below this share of the largest point's is outside the support.
_NEGLIGIBLE = 1e-16


@dataclass(frozen=True, slots=True)
class GridH0:
    """A vehicle's h0 under a grid prior."""

    mean: float
    """E[h0] (on the refined grid)."""
    grid_error: float
    """|E[h0] - the same sum unrefined|: the stated bound on the grid's error (0 under the
    NPMLE, whose atoms are the prior itself)."""
    q05: float
    q95: float
    local: bool
    """Whether some axis used a local grid (the likelihood narrower than two cells)."""


def row0_nodes(p3: BetaPrior, p0: BetaPrior) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The values c = logit p3 - log(1 - p0) and weights of the tensor Gauss rule in logit p3
    and logit p0: row 0's share of the log-odds of a safe end."""
    u3, w3 = logit_beta_jacobi(p3, P3_NODES).rule()
    logit0, w0 = logit_beta_jacobi(p0, P0_NODES).rule()
    values = (u3[:, None] + np.logaddexp(0.0, logit0)[None, :]).ravel()
    return values, np.multiply.outer(w3, w0).ravel()


def _mean_h0(
    log_s: NDArray[np.float64],
    posterior: NDArray[np.float64],
    values: NDArray[np.float64],
    weights: NDArray[np.float64],
) -> float:
    keep = posterior > 0.0
    h = special.expit(-(log_s[keep][:, None] + values[None, :]))
    return float(posterior[keep] @ (h @ weights))


def vehicle_h0(
    prior: GridPrior,
    data: PartCounts | None,
    *,
    seed: int | Sequence[int],
    refinement: int = 4,
    n_draws: int = BAND_DRAWS,
) -> GridH0:
    """E[h0], its grid error and its 90% band for a vehicle with counts `data` (None: a new
    vehicle, priced at the prior), the refined grid `refinement` times finer per axis."""
    if not (isinstance(refinement, int) and refinement >= 2):
        raise InvalidParameterError("refinement", refinement, "must be an integer >= 2")
    data = (
        data if data is not None else PartCounts(gamma=(0, 0), theta=(0, 0), p3=(0, 0), p0=(0, 0))
    )
    p3, p0 = prior.p3.posterior(*data.p3), prior.p0.posterior(*data.p0)
    values, weights = row0_nodes(p3, p0)
    grid = prior.grid
    counts = {name: np.array([data.part(name)], dtype=np.int64) for name in ("gamma", "theta")}
    along = [
        binomial_log_likelihood(grid.logit_gamma, counts["gamma"])[0],
        binomial_log_likelihood(grid.logit_theta, counts["theta"])[0],
    ]
    with np.errstate(divide="ignore"):
        log_post = np.log(prior.weights) + along[0][:, None] + along[1][None, :]
    posterior = np.exp(log_post - log_post.max())
    posterior /= posterior.sum()
    rng = np.random.default_rng(list(np.atleast_1d(seed)))
    if prior.spline is None:
        mean = _mean_h0(grid.log_s, posterior, values, weights)
        q05, q95 = _band(grid.log_s.ravel(), posterior.ravel(), p3, p0, rng, n_draws)
        return GridH0(mean=mean, grid_error=0.0, q05=q05, q95=q95, local=False)
    spans, locals_ = [], []
    for axis, name, marginal in (
        (grid.logit_gamma, "gamma", posterior.sum(axis=1)),
        (grid.logit_theta, "theta", posterior.sum(axis=0)),
    ):
        span, local = _span(axis, counts[name][0], marginal)
        spans.append(span)
        locals_.append(local)
    base = _quadrature(prior, counts, spans, 1)
    fine = _quadrature(prior, counts, spans, refinement)
    mean = _mean_h0(fine[0], fine[1], values, weights)
    error = abs(mean - _mean_h0(base[0], base[1], values, weights))
    q05, q95 = _band(fine[0].ravel(), fine[1].ravel(), p3, p0, rng, n_draws)
    return GridH0(mean=mean, grid_error=error, q05=q05, q95=q95, local=any(locals_))


def _span(
    axis: NDArray[np.float64], counts: NDArray[np.int64], marginal: NDArray[np.float64]
) -> tuple[tuple[float, float, int], bool]:
    """(start, stop, points) of the posterior's support along one axis before refinement,
    and whether it is a local grid."""
    step = float(axis[1] - axis[0])
    k, n = float(counts[0]), float(counts[1])
    if n > 0:
        rate = (k + 0.5) / (n + 1.0)
        width = 1.0 / math.sqrt((n + 1.0) * rate * (1.0 - rate))
        if width < 2 * step:
            centre = float(special.logit(rate))
            start = max(float(axis[0]), centre - _LOCAL_SPAN * width)
            stop = min(float(axis[-1]), centre + _LOCAL_SPAN * width)
            return (start, stop, _LOCAL_POINTS), True
    support = np.flatnonzero(marginal > _NEGLIGIBLE * marginal.max())
    first, last = max(int(support[0]) - 1, 0), min(int(support[-1]) + 1, axis.size - 1)
    return (float(axis[first]), float(axis[last]), last - first + 1), False


def _quadrature(
    prior: GridPrior,
    counts: dict[str, NDArray[np.int64]],
    spans: list[tuple[float, float, int]],
    refinement: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """log S and posterior weights (trapezoid in both axes) on the spans' tensor grid with
    `refinement` times the points' spacing made finer."""
    assert prior.spline is not None
    axes, rules = [], []
    for start, stop, points in spans:
        count = refinement * (points - 1) + 1 if points > 1 else 1
        axis = np.linspace(start, stop, count)
        rule = np.ones(count)
        if count > 1:
            rule[[0, -1]] = 0.5
        axes.append(axis)
        rules.append(rule)
    u, v = axes
    log_post = (
        prior.spline.log_density(u, v)
        + binomial_log_likelihood(u, counts["gamma"])[0][:, None]
        + binomial_log_likelihood(v, counts["theta"])[0][None, :]
    )
    posterior = np.exp(log_post - log_post.max()) * np.multiply.outer(rules[0], rules[1])
    posterior /= posterior.sum()
    return prior.grid.log_s_at(u, v), posterior


def _band(
    log_s: NDArray[np.float64],
    posterior: NDArray[np.float64],
    p3: BetaPrior,
    p0: BetaPrior,
    rng: np.random.Generator,
    n_draws: int,
) -> tuple[float, float]:
    """The 5% and 95% quantiles of h0 over seeded draws of the point, p3 and p0."""
    points = rng.choice(posterior.size, size=n_draws, p=posterior)
    row0 = special.logit(rng.beta(p3.a, p3.b, n_draws)) - np.log1p(-rng.beta(p0.a, p0.b, n_draws))
    h0 = special.expit(-(log_s[points] + row0))
    q05, q95 = np.quantile(h0, (0.05, 0.95))
    return float(q05), float(q95)
