"""Time of the empirical-Bayes fleet prior (docs/model.md, section 10) over a synthetic fleet.

    python -m benchmarks.bench_fleet_prior [--vehicles 10000] [--repeat 3]

The fleet: vehicles whose gamma ~ Beta(6, 14) and theta ~ Beta(4, 6) differ, p0 = 0.9,
p3 = 0.02, three simulated trips each (the counts are made once, before timing). Timed:
reading each vehicle's part counts (`PartCounts.of`, what the service does per vehicle) and
fitting the four parts (`fit_fleet_prior`, both together); the target is under 5 s at 10,000
vehicles. Each figure is the best of `--repeat` runs.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from models import PartCounts, RiskChain, StateSpace, fit_fleet_prior, simulate_trips


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    space = StateSpace.from_config()
    rng = np.random.default_rng(1)
    fleet = []
    for index in range(args.vehicles):
        gamma, theta = rng.beta(6, 14), rng.beta(4, 6)
        chain = RiskChain.from_parameters(
            space, alpha=gamma * theta, beta=gamma * (1 - theta), p0=0.9, p3=0.02
        )
        fleet.append(simulate_trips(chain, 3, seed=index).counts())
    parts, fits = [], []
    for _ in range(args.repeat):
        start = time.perf_counter()
        for counts in fleet:
            PartCounts.of(counts)
        parts.append(time.perf_counter() - start)
        start = time.perf_counter()
        fitted = fit_fleet_prior(fleet)
        fits.append(time.perf_counter() - start)
    print(f"fleet prior over {args.vehicles:,} vehicles (best of {args.repeat}):")
    print(f"  part counts alone:        {min(parts):6.3f} s")
    print(f"  fit_fleet_prior (all):    {min(fits):6.3f} s   (target < 5 s)")
    for name, fit in fitted.fits.items():
        print(
            f"  {name:5s} a = {fit.prior.a:10.4g}  b = {fit.prior.b:10.4g}  "
            f"units {fit.n_units:6d}  capped {fit.capped}"
        )


if __name__ == "__main__":
    main()
