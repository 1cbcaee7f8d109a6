"""Seeded check fleets for comparing fleet priors (docs/model.md, section 10).

Each fleet has `THIN` vehicles of 1 to 3 trips and `THICK` of 20 to 80; every vehicle's
(alpha, beta) is drawn from the fleet's law, p3 from Beta(20, 180) and p0 is 0.8 for all
(a fixed p0: the grid prior is about alpha and beta, and p0 keeps today's Beta). Trips are
simulated frame by frame (`models.simulate.simulate_trips`: exact), and each vehicle's truth
is its exact h0 (`models.exit`). The laws:

* "uniform": alpha ~ U(0.03, 0.12), beta ~ U(0.15, 0.40), independent;
* "mixture": 70% careful drivers, alpha ~ U(0.03, 0.045), beta ~ U(0.18, 0.24), and 30%
  risky ones, alpha ~ U(0.11, 0.14), beta ~ U(0.30, 0.36);
* "beta": gamma ~ Beta(12, 28), theta ~ Beta(6, 18): the Beta prior's own family.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from models.chain import RiskChain
from models.counts import TransitionCounts
from models.errors import InvalidParameterError
from models.exit import exit_analysis
from models.simulate import simulate_trips
from models.states import StateSpace

FleetLaw = Literal["uniform", "mixture", "beta"]
FLEET_LAWS: tuple[FleetLaw, ...] = ("uniform", "mixture", "beta")
#: Vehicles of 1 to 3 trips.
THIN = 300
#: Vehicles of 20 to 80 trips.
THICK = 100
#: Every vehicle's p0.
P0 = 0.8


@dataclass(frozen=True, slots=True)
class CheckFleet:
    """A simulated fleet: each vehicle's counts, trips and truth (thin vehicles first)."""

    law: FleetLaw
    seed: int
    counts: tuple[TransitionCounts, ...]
    trips: NDArray[np.int64]
    alpha: NDArray[np.float64]
    beta: NDArray[np.float64]
    p3: NDArray[np.float64]
    h0: NDArray[np.float64]
    """Each vehicle's exact h0 at its true parameters."""

    @property
    def thin(self) -> NDArray[np.bool_]:
        """The vehicles of 1 to 3 trips."""
        mask: NDArray[np.bool_] = self.trips <= 3
        return mask


def draw_alpha_beta(
    law: FleetLaw, rng: np.random.Generator, size: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """size draws of (alpha, beta) from the fleet law."""
    if law == "uniform":
        return rng.uniform(0.03, 0.12, size), rng.uniform(0.15, 0.40, size)
    if law == "mixture":
        risky = rng.random(size) < 0.3
        alpha = np.where(risky, rng.uniform(0.11, 0.14, size), rng.uniform(0.03, 0.045, size))
        beta = np.where(risky, rng.uniform(0.30, 0.36, size), rng.uniform(0.18, 0.24, size))
        return alpha, beta
    if law == "beta":
        gamma, theta = rng.beta(12.0, 28.0, size), rng.beta(6.0, 18.0, size)
        return gamma * theta, gamma * (1.0 - theta)
    raise InvalidParameterError("law", law, f"must be one of {FLEET_LAWS}")


def check_fleet(
    law: FleetLaw,
    seed: int,
    *,
    thin: int = THIN,
    thick: int = THICK,
    space: StateSpace | None = None,
) -> CheckFleet:
    """The fleet of `law` drawn with `seed` (the same seed, the same fleet)."""
    space = StateSpace.from_config() if space is None else space
    rng = np.random.default_rng([seed, FLEET_LAWS.index(law) if law in FLEET_LAWS else 0])
    n = thin + thick
    alpha, beta = draw_alpha_beta(law, rng, n)
    p3 = rng.beta(20.0, 180.0, n)
    trips = np.concatenate((rng.integers(1, 4, thin), rng.integers(20, 81, thick)))
    seeds = rng.integers(2**32, size=n)
    counts, h0 = [], np.empty(n)
    for i in range(n):
        chain = RiskChain.from_parameters(
            space, alpha=float(alpha[i]), beta=float(beta[i]), p0=P0, p3=float(p3[i])
        )
        h0[i] = exit_analysis(chain).h0
        counts.append(simulate_trips(chain, int(trips[i]), seed=int(seeds[i])).counts())
    return CheckFleet(
        law=law, seed=seed, counts=tuple(counts), trips=trips, alpha=alpha, beta=beta, p3=p3, h0=h0
    )
