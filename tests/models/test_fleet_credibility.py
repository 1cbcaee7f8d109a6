"""Credibility on simulated heterogeneous fleets (the issue's acceptance test).

Each fleet draws every vehicle's true gamma, theta, p3 and p0 from known Betas, simulates its
trips with models.simulate, fits the fleet prior by empirical Bayes on all its vehicles, and
prices the thin ones (1 to 3 trips) from their posteriors. Checked on every fleet:

* the prior recovers each part's hyperparameters within four standard errors, in
  (logit mean, log concentration), from the observed information of the beta-binomial
  likelihood (a correct fit strays that far with probability about 6e-5 per figure);
* the posterior mean E[h0] has at least 30% lower mean squared error against the true h0
  than the MLE. Where the MLE is not identifiable (A + B = 0: no deviation seen) its h0
  counts as 0, which is also its h0 wherever A = 0: no error seen, so alpha's MLE is 0 and
  the accident unreachable (with A + B = 0 that is one of the maximising alphas);
* the posterior median (the band's q50) has at least 15% lower mean squared log error,
  over the vehicles whose MLE h0 is positive (log 0 is no error one can average; the
  vehicles left out are those the MLE prices at nothing, which would only favour the
  posterior further);
* the 90% band (q05..q95) covers the true h0 for 85% to 95% of the thin vehicles (300 per
  fleet: a calibrated band's coverage has a binomial sd of 1.7%, so the range is three of
  them on either side).

`python -m tests.models.test_fleet_credibility` prints the figures of every fleet (the table
in docs/model.md section 10).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy import special

from models import (
    PARTS,
    BetaPrior,
    FleetPrior,
    PartCounts,
    PricingPosterior,
    RiskChain,
    StateSpace,
    TransitionCounts,
    beta_binomial_log_likelihood,
    exit_analysis,
    fit_fleet_prior,
    fit_risk_model,
    simulate_trips,
)

SPACE = StateSpace.from_config()
#: The true fleet: gamma of mean 0.3, theta 0.5, p3 0.1 (trips of about 100 transitions),
#: p0 0.8; each spread like a fleet of different drivers. h0 then spans 1e-6 to 1e-1 per
#: trip, its median near 4e-4.
TRUE_PRIOR = FleetPrior(
    gamma=BetaPrior(6.0, 14.0),
    theta=BetaPrior(10.0, 10.0),
    p3=BetaPrior(20.0, 180.0),
    p0=BetaPrior(40.0, 10.0),
)
THIN_VEHICLES = 300
THIN_TRIPS = (1, 3)
#: Vehicles with hours of driving, as a tenant's fleet has them; with the thin ones they
#: identify the prior's spread, which the thin ones alone barely do.
FIT_VEHICLES = 120
FIT_TRIPS = (20, 60)
SEEDS = (1, 2, 3, 4, 5, 6)


@dataclass(frozen=True, slots=True)
class FleetFigures:
    """One simulated fleet's checks."""

    seed: int
    prior: FleetPrior
    #: Per part, (logit mean, log concentration) off the truth in standard errors.
    recovery_z: dict[str, tuple[float, float]]
    mse_mle: float
    mse_posterior: float
    msle_mle: float
    msle_posterior: float
    coverage: float
    mle_zero_share: float
    """Thin vehicles whose MLE h0 is 0 (no error seen), the unidentifiable ones included."""
    mse_identifiable_mle: float
    """The MSE over the thin vehicles whose MLE is identifiable (A + B > 0) alone."""
    mse_identifiable_posterior: float
    largest_numerical_error: float

    @property
    def mse_reduction(self) -> float:
        return 1.0 - self.mse_posterior / self.mse_mle

    @property
    def msle_reduction(self) -> float:
        return 1.0 - self.msle_posterior / self.msle_mle

    @property
    def mse_reduction_identifiable(self) -> float:
        return 1.0 - self.mse_identifiable_posterior / self.mse_identifiable_mle


def simulate_fleet(seed: int) -> tuple[list[TransitionCounts], NDArray[np.float64]]:
    """Every vehicle's counts (the thin ones first) and its true h0."""
    rng = np.random.default_rng(seed)
    n = THIN_VEHICLES + FIT_VEHICLES
    truth = {name: rng.beta(p.a, p.b, size=n) for name, p in zip(PARTS, _priors(), strict=True)}
    trips = np.concatenate(
        (
            rng.integers(THIN_TRIPS[0], THIN_TRIPS[1] + 1, size=THIN_VEHICLES),
            rng.integers(FIT_TRIPS[0], FIT_TRIPS[1] + 1, size=FIT_VEHICLES),
        )
    )
    fleet, h0 = [], np.empty(n)
    for i in range(n):
        gamma, theta = truth["gamma"][i], truth["theta"][i]
        chain = RiskChain.from_parameters(
            SPACE,
            alpha=gamma * theta,
            beta=gamma * (1 - theta),
            p0=truth["p0"][i],
            p3=truth["p3"][i],
        )
        h0[i] = exit_analysis(chain).h0
        fleet.append(simulate_trips(chain, int(trips[i]), seed=int(rng.integers(2**32))).counts())
    return fleet, h0


def _priors() -> tuple[BetaPrior, ...]:
    return tuple(TRUE_PRIOR.part(name) for name in PARTS)


def recovery_z(fleet: list[TransitionCounts], fitted: FleetPrior) -> dict[str, tuple[float, float]]:
    """Each part's fitted (logit mu, log s) minus the truth's, in standard errors."""
    z = {}
    for name in PARTS:
        pairs = np.array([PartCounts.of(counts).part(name) for counts in fleet])
        seen = pairs[:, 1] > 0
        prior, true = fitted.part(name), TRUE_PRIOR.part(name)
        at = np.array([special.logit(prior.mean), math.log(prior.concentration)])
        truth = np.array([special.logit(true.mean), math.log(true.concentration)])
        deviation = (at - truth) / standard_errors(pairs[seen, 0], pairs[seen, 1], at)
        z[name] = (float(deviation[0]), float(deviation[1]))
    return z


def standard_errors(
    k: NDArray[np.int64], n: NDArray[np.int64], at: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Standard errors of the beta-binomial MLE in (logit mu, log s), from the inverse of the
    observed information: a central-difference Hessian of the log-likelihood at the fit."""

    def log_likelihood(x: NDArray[np.float64]) -> float:
        mu, s = float(special.expit(x[0])), math.exp(x[1])
        return beta_binomial_log_likelihood(k, n, mu * s, (1 - mu) * s)

    step = 1e-3
    hessian = np.empty((2, 2))
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * step, np.eye(2)[j] * step
            hessian[i, j] = (
                log_likelihood(at + ei + ej)
                - log_likelihood(at + ei - ej)
                - log_likelihood(at - ei + ej)
                + log_likelihood(at - ei - ej)
            ) / (4 * step * step)
    errors: NDArray[np.float64] = np.sqrt(np.diag(np.linalg.inv(-hessian)))
    return errors


def fleet_figures(seed: int) -> FleetFigures:
    fleet, true_h0 = simulate_fleet(seed)
    fitted = fit_fleet_prior(fleet)
    assert not any(fit.capped for fit in fitted.fits.values())
    prior = fitted.prior
    n = THIN_VEHICLES
    mle, mean, median, low, high = (np.empty(n) for _ in range(5))
    identifiable = np.empty(n, dtype=np.bool_)
    largest_error = 0.0
    for i in range(n):
        counts = fleet[i]
        fit = fit_risk_model(counts)
        identifiable[i] = fit.alpha.identifiable
        mle[i] = exit_analysis(fit.chain()).h0 if identifiable[i] else 0.0
        model = PricingPosterior(SPACE, prior.posterior(counts), (1.0,))
        frequency = model.frequency()
        largest_error = max(largest_error, frequency.relative_error)
        band = model.band([seed, i])
        mean[i], median[i], low[i], high[i] = frequency.mean, band.q50, band.q05, band.q95
    truth = true_h0[:n]
    positive = mle > 0
    return FleetFigures(
        seed=seed,
        prior=prior,
        recovery_z=recovery_z(fleet, prior),
        mse_mle=float(np.mean((mle - truth) ** 2)),
        mse_posterior=float(np.mean((mean - truth) ** 2)),
        msle_mle=float(np.mean(np.log(mle[positive] / truth[positive]) ** 2)),
        msle_posterior=float(np.mean(np.log(median[positive] / truth[positive]) ** 2)),
        coverage=float(np.mean((low <= truth) & (truth <= high))),
        mle_zero_share=float(1 - positive.mean()),
        mse_identifiable_mle=float(np.mean((mle - truth)[identifiable] ** 2)),
        mse_identifiable_posterior=float(np.mean((mean - truth)[identifiable] ** 2)),
        largest_numerical_error=largest_error,
    )


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS)
def test_credibility_on_a_simulated_fleet(seed: int) -> None:
    figures = fleet_figures(seed)
    for name, (z_mean, z_concentration) in figures.recovery_z.items():
        assert abs(z_mean) < 4, name
        assert abs(z_concentration) < 4, name
    assert figures.mse_reduction >= 0.30
    assert figures.msle_reduction >= 0.15
    assert 0.85 <= figures.coverage <= 0.95
    assert figures.largest_numerical_error < 0.01


def main() -> None:
    print(
        f"{'seed':>4} {'MSE':>6} {'(id.)':>6} {'MSLE':>6} {'cover':>6} {'MLE=0':>6} "
        f"{'max err':>8}  prior (a, b) per part; recovery z (mean, concentration)"
    )
    for seed in SEEDS:
        f = fleet_figures(seed)
        prior = "  ".join(
            f"{name} ({f.prior.part(name).a:.1f}, {f.prior.part(name).b:.1f}) "
            f"z {f.recovery_z[name][0]:+.1f} {f.recovery_z[name][1]:+.1f}"
            for name in PARTS
        )
        print(
            f"{seed:>4} {f.mse_reduction:>6.1%} {f.mse_reduction_identifiable:>6.1%} "
            f"{f.msle_reduction:>6.1%} {f.coverage:>6.3f} {f.mle_zero_share:>6.1%} "
            f"{f.largest_numerical_error:>8.1e}  {prior}"
        )


if __name__ == "__main__":
    main()
