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

With a `trip_spread` s > 0 a driver's trips differ: each trip's alpha is
expit(logit alpha + s z), z standard normal, beta the driver's; its truth is then its mean
h0 over that trip law (Gauss-Hermite, `TRUTH_NODES` nodes), which convexity puts above h0 at
its alpha. Each vehicle's between-trip moments come from its trips' own counts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import special

from models.chain import RiskChain
from models.counts import TransitionCounts
from models.credibility import trip_part_counts
from models.errors import InvalidParameterError
from models.exit import exit_analysis
from models.normal_rule import standard_normal_rule
from models.simulate import SimulatedTrips, simulate_trips
from models.states import StateSpace
from models.trip_history import PartMoments

FleetLaw = Literal["uniform", "mixture", "beta"]
FLEET_LAWS: tuple[FleetLaw, ...] = ("uniform", "mixture", "beta")
#: Vehicles of 1 to 3 trips.
THIN = 300
#: Vehicles of 20 to 80 trips.
THICK = 100
#: Every vehicle's p0.
P0 = 0.8
#: Gauss-Hermite nodes of a driver's mean h0 over its trips' alphas.
TRUTH_NODES = 24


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
    """Each vehicle's exact h0 at its true parameters (its mean over its trips' law)."""
    moments: tuple[tuple[PartMoments, ...], ...]
    """Each vehicle's between-trip moments, from its trips' counts."""
    trip_spread: float = 0.0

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
    trip_spread: float = 0.0,
) -> CheckFleet:
    """The fleet of `law` drawn with `seed` (the same seed, the same fleet), its drivers'
    trips varying by `trip_spread` in logit alpha (0: every trip of a driver alike)."""
    if not 0.0 <= trip_spread <= 2.0:
        raise InvalidParameterError("trip_spread", trip_spread, "must lie in [0, 2]")
    space = StateSpace.from_config() if space is None else space
    rng = np.random.default_rng([seed, FLEET_LAWS.index(law) if law in FLEET_LAWS else 0])
    n = thin + thick
    alpha, beta = draw_alpha_beta(law, rng, n)
    p3 = rng.beta(20.0, 180.0, n)
    trips = np.concatenate((rng.integers(1, 4, thin), rng.integers(20, 81, thick)))
    seeds = rng.integers(2**32, size=n)
    counts, moments, h0 = [], [], np.empty(n)
    for i in range(n):
        if trip_spread == 0.0:
            chain = _chain(space, alpha[i], beta[i], p3[i])
            h0[i] = exit_analysis(chain).h0
            simulated = [simulate_trips(chain, int(trips[i]), seed=int(seeds[i]))]
        else:
            h0[i] = _mean_h0_over_trips(space, alpha[i], beta[i], p3[i], trip_spread)
            simulated = _varying_trips(
                space, alpha[i], beta[i], p3[i], trip_spread, int(trips[i]), int(seeds[i])
            )
        counts.append(TransitionCounts.total([trip.counts() for trip in simulated]))
        matrices = np.concatenate([trip.trip_matrices() for trip in simulated])
        moments.append(PartMoments.of_trips(trip_part_counts(matrices, space.conflict_state)))
    return CheckFleet(
        law=law,
        seed=seed,
        counts=tuple(counts),
        trips=trips,
        alpha=alpha,
        beta=beta,
        p3=p3,
        h0=h0,
        moments=tuple(moments),
        trip_spread=trip_spread,
    )


def _chain(space: StateSpace, alpha: float, beta: float, p3: float) -> RiskChain:
    return RiskChain.from_parameters(
        space, alpha=float(alpha), beta=float(beta), p0=P0, p3=float(p3)
    )


def _trip_alphas(alpha: float, spread: float, z: NDArray[np.float64]) -> NDArray[np.float64]:
    values: NDArray[np.float64] = special.expit(special.logit(alpha) + spread * z)
    return values


def _varying_trips(
    space: StateSpace, alpha: float, beta: float, p3: float, spread: float, n_trips: int, seed: int
) -> list[SimulatedTrips]:
    """n_trips trips, each with its own alpha drawn about the driver's."""
    rng = np.random.default_rng(seed)
    alphas = np.minimum(_trip_alphas(alpha, spread, rng.standard_normal(n_trips)), 0.999 - beta)
    seeds = rng.integers(2**32, size=n_trips)
    return [
        simulate_trips(_chain(space, a, beta, p3), 1, seed=int(s))
        for a, s in zip(alphas, seeds, strict=True)
    ]


def _mean_h0_over_trips(
    space: StateSpace, alpha: float, beta: float, p3: float, spread: float
) -> float:
    """A driver's mean h0 over its trips' alphas (Gauss-Hermite in z)."""
    z, w = standard_normal_rule(TRUTH_NODES)
    alphas = np.minimum(_trip_alphas(alpha, spread, z), 0.999 - beta)
    values = [exit_analysis(_chain(space, a, beta, p3)).h0 for a in alphas]
    return float(np.dot(w, values))
