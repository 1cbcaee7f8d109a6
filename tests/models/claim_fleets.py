"""Simulated claim fleets and references written out, for the tests of the calibration
(docs/model.md, section 11)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Floats = NDArray[np.float64]
Ints = NDArray[np.int64]

#: The true claims per accident of the simulated fleets.
KAPPA = 0.5


def simulated_fleet(
    rng: np.random.Generator,
    vehicles: int,
    *,
    b: float = 1.0,
    kappa: float = KAPPA,
    rows_per_vehicle: int = 1,
    h0_sigma: float = 0.8,
) -> tuple[Ints, Floats, Ints, Floats]:
    """(vehicle, trips, claims, h0): h0 per vehicle lognormal around 1e-3 with log-sd
    `h0_sigma`, 500 to 3000 trips per row, claims ~ Poisson(kappa trips h0^b)."""
    h_vehicle = np.exp(rng.normal(math.log(1e-3), h0_sigma, vehicles))
    vehicle = np.repeat(np.arange(vehicles), rows_per_vehicle)
    trips = rng.uniform(500.0, 3000.0, vehicle.size)
    h0 = h_vehicle[vehicle]
    claims = rng.poisson(kappa * trips * h0**b)
    return vehicle, trips, claims, h0


def newton_elastic(trips: Floats, claims: Ints, h0: Floats) -> tuple[float, float, float]:
    """(kappa, b, b_se) by Newton's method on the uncentred design [1, log h0], written out:
    score X'(N - m), information X' diag(m) X, b_se from the inverse information."""
    design = np.column_stack((np.ones_like(h0), np.log(h0)))
    params = np.array([math.log(claims.sum() / np.sum(trips * h0)), 1.0])
    for _ in range(100):
        expected = trips * np.exp(design @ params)
        information = design.T @ (expected[:, None] * design)
        step = np.linalg.solve(information, design.T @ (claims - expected))
        params = params + step
        if np.max(np.abs(step)) < 1e-14:
            break
    expected = trips * np.exp(design @ params)
    covariance = np.linalg.inv(design.T @ (expected[:, None] * design))
    return math.exp(params[0]), float(params[1]), math.sqrt(covariance[1, 1])


def deviance_by_hand(claims: Ints, expected: Floats) -> float:
    """2 sum [N log(N/m) - (N - m)], the N = 0 terms written separately."""
    n = claims.astype(np.float64)
    positive = n > 0
    ratio_terms = n[positive] * np.log(n[positive] / expected[positive])
    return float(2.0 * (ratio_terms.sum() - np.sum(n - expected)))
