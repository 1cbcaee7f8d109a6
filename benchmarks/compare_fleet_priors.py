"""The NPMLE, smooth and Beta fleet priors compared on the check fleets (docs/model.md,
section 10).

    python -m benchmarks.compare_fleet_priors [--laws uniform mixture beta] [--seeds 1 2 3 4 5 6]

Per fleet and seed, per prior: thin vehicles' mean E[h0] over their mean true h0; a new
vehicle's E[h0] over the fleet's mean true h0; the 90% band's coverage of the truth for thin
vehicles and for those of 20+ trips; the squared error of E[h0] over the MLE's (0 where the
MLE is not identifiable or sees no error), thin and 20+; on the "beta" fleet, the share of
the Beta prior's advantage over the MLE in thin squared error that each prior keeps.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from models import PricingPosterior, exit_analysis, fit_fleet_prior, fit_risk_model
from models.check_fleets import FLEET_LAWS, CheckFleet, FleetLaw, check_fleet
from models.credibility import PartCounts, VehiclePosterior
from models.grid_posterior import vehicle_h0
from models.grid_prior import fit_grid_prior

PRIORS = ("npmle", "smooth", "beta")


@dataclass(frozen=True, slots=True)
class PriorFigures:
    """One prior's figures on one fleet."""

    prior: str
    thin_balance: float
    new_balance: float
    thin_coverage: float
    thick_coverage: float
    thin_mse_ratio: float
    """MSE of E[h0] over the MLE's, thin vehicles."""
    thick_mse_ratio: float
    thin_mse: float
    mle_thin_mse: float
    largest_grid_error: float
    """The largest stated grid error of E[h0], relative to E[h0]."""


def mle_h0(fleet: CheckFleet) -> NDArray[np.float64]:
    """Each vehicle's h0 at its MLE; 0 where alpha and beta are not identifiable."""
    values = np.zeros(len(fleet.counts))
    for i, counts in enumerate(fleet.counts):
        fit = fit_risk_model(counts)
        if fit.alpha.identifiable:
            values[i] = exit_analysis(fit.chain()).h0
    return values


def prior_estimates(
    fleet: CheckFleet, prior: str
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
    """Each vehicle's (E[h0], q05, q95) rows, a new vehicle's E[h0] and the largest relative
    grid error."""
    data = [PartCounts.of(counts) for counts in fleet.counts]
    space = fleet.counts[0].space
    rows = np.empty((len(data), 3))
    if prior == "beta":
        fitted = fit_fleet_prior(fleet.counts).prior
        for i, counts in enumerate(fleet.counts):
            model = PricingPosterior(space, fitted.posterior(counts), (1.0,))
            band = model.band([fleet.seed, i])
            rows[i] = model.frequency().mean, band.q05, band.q95
        empty = VehiclePosterior(
            gamma=fitted.gamma, theta=fitted.theta, p3=fitted.p3, p0=fitted.p0, credibility={}
        )
        new = PricingPosterior(space, empty, (1.0,)).frequency().mean
        return rows, rows[:, 0] * 0.0, new, 0.0
    grid_prior = fit_grid_prior(space, data, kind="smooth" if prior == "smooth" else "npmle")
    errors = np.empty(len(data))
    for i, d in enumerate(data):
        result = vehicle_h0(grid_prior, d, seed=[fleet.seed, i])
        rows[i] = result.mean, result.q05, result.q95
        errors[i] = result.grid_error / result.mean
    new = vehicle_h0(grid_prior, None, seed=fleet.seed).mean
    return rows, errors, new, float(errors.max())


def compare(fleet: CheckFleet, prior: str, mle: NDArray[np.float64]) -> PriorFigures:
    """`prior`'s figures on `fleet` against the MLE's h0 `mle`."""
    rows, _, new, largest = prior_estimates(fleet, prior)
    truth, thin = fleet.h0, fleet.thin
    covered = (rows[:, 1] <= truth) & (truth <= rows[:, 2])
    squared, squared_mle = (rows[:, 0] - truth) ** 2, (mle - truth) ** 2
    return PriorFigures(
        prior=prior,
        thin_balance=float(rows[thin, 0].mean() / truth[thin].mean()),
        new_balance=float(new / truth.mean()),
        thin_coverage=float(covered[thin].mean()),
        thick_coverage=float(covered[~thin].mean()),
        thin_mse_ratio=float(squared[thin].mean() / squared_mle[thin].mean()),
        thick_mse_ratio=float(squared[~thin].mean() / squared_mle[~thin].mean()),
        thin_mse=float(squared[thin].mean()),
        mle_thin_mse=float(squared_mle[thin].mean()),
        largest_grid_error=largest,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--laws", nargs="+", choices=FLEET_LAWS, default=list(FLEET_LAWS))
    parser.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3, 4, 5, 6])
    args = parser.parse_args()
    print(
        "| fleet | seed | prior | thin E/true | new E/true | cover thin | cover 20+ "
        "| MSE/MLE thin | MSE/MLE 20+ | Beta's advantage kept | grid error |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    law: FleetLaw
    for law in args.laws:
        for seed in args.seeds:
            fleet = check_fleet(law, seed)
            mle = mle_h0(fleet)
            figures = {prior: compare(fleet, prior, mle) for prior in PRIORS}
            beta_gain = figures["beta"].mle_thin_mse - figures["beta"].thin_mse
            for prior, f in figures.items():
                kept = f"{(f.mle_thin_mse - f.thin_mse) / beta_gain:.3f}" if law == "beta" else ""
                print(
                    f"| {law} | {seed} | {prior} | {f.thin_balance:.3f} | {f.new_balance:.3f} "
                    f"| {f.thin_coverage:.3f} | {f.thick_coverage:.3f} "
                    f"| {f.thin_mse_ratio:.3g} | {f.thick_mse_ratio:.3f} | {kept} "
                    f"| {f.largest_grid_error:.1e} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
