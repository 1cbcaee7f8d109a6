"""Time the smooth grid prior's fit on a large fleet and one vehicle's E[h0] on it
(docs/model.md, section 10).

    python -m benchmarks.bench_grid_prior [--vehicles 10000] [--repeats 3]

The fleet is drawn quickly: each vehicle's (alpha, beta) from the "mixture" check-fleet law,
its trips as in the check fleets (three in four of 1 to 3, the rest of 20 to 80), and its
counts as binomials of about the check fleets' sizes (`GAMMA_TRIALS` gamma trials and about
gamma's share of them as theta trials per trip), not frame by frame: the fit only sees the
counts. Prints the median over `repeats` of the fit's wall time, and of a vehicle's cold
`vehicle_h0` (a vehicle not priced before, its band's draws included).
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from models import StateSpace
from models.check_fleets import draw_alpha_beta
from models.credibility import PartCounts
from models.grid_posterior import vehicle_h0
from models.grid_prior import fit_grid_prior

#: Gamma trials per trip (the check fleets' thin vehicles have about 317).
GAMMA_TRIALS = 300
#: p3's and p0's trials per trip.
P3_TRIALS, P0_TRIALS = 15, 13


def binomial_fleet(size: int, seed: int) -> list[PartCounts]:
    """`size` vehicles' counts drawn as binomials from the mixture law."""
    rng = np.random.default_rng(seed)
    alpha, beta = draw_alpha_beta("mixture", rng, size)
    gamma, theta = alpha + beta, alpha / (alpha + beta)
    thin = rng.random(size) < 0.75
    trips = np.where(thin, rng.integers(1, 4, size), rng.integers(20, 81, size))
    gamma_n = rng.binomial(GAMMA_TRIALS * trips, 0.9)
    gamma_k = rng.binomial(gamma_n, gamma)
    theta_n = rng.binomial(gamma_k, 0.25)
    theta_k = rng.binomial(theta_n, theta)
    p3_n, p0_n = P3_TRIALS * trips, P0_TRIALS * trips
    p3_k, p0_k = rng.binomial(p3_n, 0.1), rng.binomial(p0_n, 0.8)
    return [
        PartCounts(
            gamma=(int(gamma_k[i]), int(gamma_n[i])),
            theta=(int(theta_k[i]), int(theta_n[i])),
            p3=(int(p3_k[i]), int(p3_n[i])),
            p0=(int(p0_k[i]), int(p0_n[i])),
        )
        for i in range(size)
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=10_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    space = StateSpace.from_config()
    data = binomial_fleet(args.vehicles, seed=1)
    fits = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        prior = fit_grid_prior(space, data, kind="smooth")
        fits.append(time.perf_counter() - start)
    assert prior.spline is not None
    print(
        f"fit of {args.vehicles} vehicles: median {statistics.median(fits):.2f} s "
        f"(basis {prior.spline.basis_size}, penalty {prior.spline.penalty:g})"
    )
    means = []
    for i in range(max(args.repeats, 25)):
        start = time.perf_counter()
        vehicle_h0(prior, data[i], seed=i)
        means.append(time.perf_counter() - start)
    print(f"one vehicle's E[h0] and band, cold: median {1e3 * statistics.median(means):.2f} ms")


if __name__ == "__main__":
    main()
