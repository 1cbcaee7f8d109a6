"""A driver's long-run accidents per trip when its trips differ (docs/model.md, section 10,
"Between-trip dispersion").

Under a trip random effect with between-trip correlation rho, a trip's gamma_t (and theta_t)
varies about the driver's gamma with Var gamma_t = rho gamma (1 - gamma): the intraclass
correlation of a beta-binomial. A trip's accident probability is h0 at its own (gamma_t,
theta_t), and what the driver costs per trip in the long run is its mean over the trip law,
E_t[h0(gamma_t, theta_t)], which convexity puts above h0 at (gamma, theta): h0 grows roughly
as alpha^(D - c). The trip law is taken logit-normal, logit gamma_t = logit gamma + s z with
s^2 = rho / (gamma (1 - gamma)) (the delta method's variance for that Var gamma_t), z
standard normal, and the same z moves theta: one trip factor, a trip in which the driver errs
more often being one in which its errors are a larger share of its departures (the moments
kept per part say nothing of how the parts co-vary between trips; with alpha varying and
beta fixed, as in the check fleet, logit gamma and logit theta move together). The mean is a
Gauss-Hermite rule of `TRIP_NODES` nodes; its error against twice the nodes is in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

from models.errors import InvalidParameterError
from models.normal_rule import standard_normal_rule

#: Gauss-Hermite nodes of the trip law.
TRIP_NODES = 6
_TINY = float(np.finfo(np.float64).tiny)
_EPSILON = float(np.finfo(np.float64).epsneg)


@dataclass(frozen=True, slots=True)
class TripEffect:
    """The between-trip correlations of gamma and theta a driver's trips vary by (one trip
    factor moves both)."""

    gamma_rho: float = 0.0
    theta_rho: float = 0.0
    nodes: int = TRIP_NODES

    def __post_init__(self) -> None:
        for name in ("gamma_rho", "theta_rho"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise InvalidParameterError(name, value, "must lie in [0, 1]")
        if not (isinstance(self.nodes, int) and 1 <= self.nodes <= 64):
            raise InvalidParameterError("nodes", self.nodes, "must be an integer in 1..64")

    @property
    def varies(self) -> bool:
        """Whether trips differ at all (else the trip law is the driver's point)."""
        return self.gamma_rho > 0.0 or self.theta_rho > 0.0

    def trip_points(
        self, gamma: NDArray[np.float64], theta: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The trip law's nodes about each driver point (gamma, theta): gamma_t and theta_t
        with a last axis of the rule's K points, and the K weights (summing to 1)."""
        z, weights = standard_normal_rule(self.nodes)
        zg = zt = z
        g = np.asarray(gamma, dtype=np.float64)[..., None]
        t = np.asarray(theta, dtype=np.float64)[..., None]
        gamma_t = _spread(g, self.gamma_rho, zg)
        theta_t = _spread(t, self.theta_rho, zt)
        return gamma_t, theta_t, weights


def _spread(p: NDArray[np.float64], rho: float, z: NDArray[np.float64]) -> NDArray[np.float64]:
    """expit(logit p + s z), s^2 = rho / (p (1 - p)); p itself where rho = 0 (a draw of p
    at 0 or 1, where s is infinite, is kept off them by the smallest steps there are)."""
    if rho == 0.0:
        return np.broadcast_to(p, p.shape[:-1] + z.shape)
    p = np.clip(p, _TINY, 1.0 - _EPSILON)
    scale = np.sqrt(rho / (p * (1.0 - p)))
    values: NDArray[np.float64] = special.expit(special.logit(p) + scale * z)
    return values
