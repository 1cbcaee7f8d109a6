"""Balance: what a fleet prior prices a new vehicle at, against what the fleet's vehicles cost in
the long run (docs/model.md, section 10, "Balance").

The fleet's long-run mean h0 is estimated from its own vehicles without the prior (with it, at
a prior fitted to the fleet, the comparison would come out 1 by construction): the vehicles are
selected by exposure (trips driven, and counts to estimate from: trials of every part and two
trip ends), not by the errors they showed; each gives its own h0,
nearly unbiased (`h0_estimates`); every selected vehicle weighs the same. h0 is far from
symmetric over a fleet (it grows like alpha^(D - c)), so the interval is a bootstrap-t over the
vehicles rather than the mean plus or minus 1.96 standard errors, which falls short on the side
of the few costly vehicles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from models.chain import chain_bands, row0_probabilities
from models.counts import TransitionCounts
from models.credibility import PARTS, FleetPrior, PartCounts
from models.errors import InvalidParameterError
from models.exit import exit_probabilities_from_zero
from models.posterior import PricingPosterior
from models.states import StateSpace

#: Trips a vehicle needs to count towards the fleet's long-run mean by default: enough that
#: its h0 is estimated from its own data.
MIN_TRIPS = 20
#: The least vehicles a long-run mean is given for: below about 30 a bootstrap over them says
#: little (one costly vehicle among ten made the interval's top 10^6 times its mean).
MIN_VEHICLES = 30
#: Parametric bootstrap draws per vehicle for the bias of its h0 (`h0_estimates`).
BIAS_DRAWS = 200
#: Bootstrap resamples of the vehicles for the interval of the fleet's mean.
INTERVAL_RESAMPLES = 2000
#: The interval's level.
LEVEL = 0.95
#: The most resampled values `_bootstrap_t` holds at once (about 24 MB at its peak).
_RESAMPLED_VALUES = 1_000_000
#: The most redrawn points `h0_estimates` solves at once (about 30 MB of bands at D = 8).
_REDRAWN_POINTS = 50_000
#: Where p3 sits in `PARTS`: its count of successes is fixed by the trips, not drawn.
_P3 = PARTS.index("p3")


@dataclass(frozen=True, slots=True)
class FleetMeanH0:
    """The fleet's long-run mean h0, each selected vehicle weighing the same: the mean, its
    standard error, its bootstrap-t interval at `LEVEL`, and how the vehicles were chosen."""

    mean: float
    standard_error: float
    low: float
    high: float
    n_vehicles: int
    """The vehicles selected."""
    min_trips: int
    """The trips a vehicle needed to be selected."""


@dataclass(frozen=True, slots=True)
class Balance:
    """A prior's predictive mean of h0 (what it prices a new vehicle at) against the fleet's
    long-run mean."""

    predictive_mean: float
    fleet: FleetMeanH0

    @property
    def ratio(self) -> float:
        """Predictive mean over the fleet's long-run mean: 1 for a prior in balance."""
        return self.predictive_mean / self.fleet.mean

    @property
    def ratio_interval(self) -> tuple[float, float | None]:
        """The ratio at the ends of the fleet mean's interval (the ratio's interval, the
        predictive mean being exact); its upper end None where the interval reaches 0."""
        high = self.predictive_mean / self.fleet.low if self.fleet.low > 0.0 else None
        return self.predictive_mean / self.fleet.high, high


def predictive_mean_h0(prior: FleetPrior, space: StateSpace) -> float:
    """E[h0] of a vehicle with no data under `prior`, by the quote's quadrature (p0 from its
    Beta, as for any vehicle without a density model; over the prior's trip law where its
    trips vary): what the prior prices a new vehicle at."""
    posterior = prior.posterior(TransitionCounts.zeros(space))
    model = PricingPosterior(space, posterior, shares=[1.0], trips=prior.trip_effect())
    return model.frequency().mean


def fleet_balance(
    prior: FleetPrior,
    space: StateSpace,
    fleet: Sequence[TransitionCounts],
    *,
    seed: int = 0,
    min_trips: int = MIN_TRIPS,
    min_vehicles: int = MIN_VEHICLES,
) -> Balance | None:
    """The prior's balance against `fleet` (`fleet_mean_h0` of its vehicles, from `seed`);
    None when the fleet has fewer than `min_vehicles` vehicles of `min_trips` trips or more
    to measure it on."""
    vehicles = [(PartCounts.of(counts), counts.n_trips) for counts in fleet]
    try:
        mean = fleet_mean_h0(
            space, vehicles, seed=seed, min_trips=min_trips, min_vehicles=min_vehicles
        )
    except InvalidParameterError as exc:
        if exc.field != "fleet":
            raise
        return None
    return Balance(predictive_mean=predictive_mean_h0(prior, space), fleet=mean)


def h0_of_parts(
    space: StateSpace,
    gamma: NDArray[np.float64],
    theta: NDArray[np.float64],
    p3: NDArray[np.float64],
    p0: NDArray[np.float64],
) -> NDArray[np.float64]:
    """h0 of the paper's chain at each point of part probabilities (broadcast together):
    alpha = gamma theta, beta = gamma (1 - theta), p0 the state-0 stay of frames that do not
    end the trip."""
    alpha, beta = gamma * theta, gamma * (1.0 - theta)
    p1, p2 = row0_probabilities(p0, p3)
    up, down, _ = chain_bands(space, alpha, beta, p1, p2, p3)
    return exit_probabilities_from_zero(up, down)


def h0_estimates(
    space: StateSpace,
    vehicles: Sequence[PartCounts],
    rng: np.random.Generator,
    *,
    draws: int = BIAS_DRAWS,
) -> NDArray[np.float64]:
    """Each vehicle's h0 from its own counts, its bias taken off by a parametric bootstrap:
    2 f(q) - mean f(q*), f = `h0_of_parts`, q the parts' estimates and q* redrawn from them.
    gamma, theta and p0 are binomial proportions of their trials. p3 is not: its successes
    (trips ended from free driving) are fixed by the trips driven and its trials (moves out
    of free driving) are what varies, inverse binomial sampling, so its estimate is Haldane's
    unbiased (k - 1) / (n - 1) and its redraws negative binomial. An estimate can be below 0
    for a vehicle with a very wide likelihood, which a fleet's mean keeps as it is (clipping
    would bias it). p3's trials are redrawn with the other parts' trials held as observed (a
    conditional approximation: p0's trials are p3's less its successes). The vehicles are
    redrawn a block at a time, all of a block's draws in one array step. A part without
    trials, or with fewer than two trip ends, is an InvalidParameterError naming it and the
    vehicle."""
    k = np.array([[parts.part(name)[0] for name in PARTS] for parts in vehicles], dtype=float)
    n = np.array([[parts.part(name)[1] for name in PARTS] for parts in vehicles], dtype=float)
    k, n = k.reshape(-1, len(PARTS)), n.reshape(-1, len(PARTS))
    short = (n == 0) | ((np.arange(len(PARTS)) == _P3) & (k < 2))
    if short.any():
        vehicle, part = (int(index) for index in np.argwhere(short)[0])
        raise InvalidParameterError(
            f"vehicles[{vehicle}].{PARTS[part]}",
            vehicles[vehicle].part(PARTS[part]),
            "has too few counts to estimate",
        )
    q = k / n
    q[:, _P3] = (k[:, _P3] - 1.0) / (n[:, _P3] - 1.0)
    estimates = np.empty(q.shape[0])
    block = max(1, _REDRAWN_POINTS // draws)
    for start in range(0, q.shape[0], block):
        rows = slice(start, start + block)
        trials, successes, shares = n[rows, None, :], k[rows, None, :], q[rows, None, :]
        size = (shares.shape[0], draws, len(PARTS))
        redrawn = rng.binomial(trials.astype(np.int64), shares, size=size) / trials
        ends = successes[..., _P3]
        moves = ends + rng.negative_binomial(ends.astype(np.int64), shares[..., _P3], size=size[:2])
        redrawn[..., _P3] = (ends - 1.0) / (moves - 1.0)
        at_estimates = h0_of_parts(space, *q[rows].T)
        redrawn_mean = h0_of_parts(space, *np.moveaxis(redrawn, -1, 0)).mean(axis=1)
        estimates[rows] = 2.0 * at_estimates - redrawn_mean
    return estimates


def fleet_mean_h0(
    space: StateSpace,
    fleet: Sequence[tuple[PartCounts, int]],
    *,
    seed: int,
    min_trips: int = MIN_TRIPS,
    min_vehicles: int = MIN_VEHICLES,
) -> FleetMeanH0:
    """The long-run mean h0 of a fleet given as (counts, trips) per vehicle: the mean of
    `h0_estimates` over the vehicles of at least `min_trips` trips that can be estimated, its
    standard error and its bootstrap-t interval, all from `seed`. Fewer than `min_vehicles`
    (and than 2) such vehicles, or estimates without spread or with a mean not above 0, is
    an InvalidParameterError naming `fleet`."""
    if min_trips < 1:
        raise InvalidParameterError("min_trips", min_trips, "must be >= 1")
    selected = [
        parts
        for parts, trips in fleet
        if trips >= min_trips
        and all(parts.part(name)[1] > 0 for name in PARTS)
        and parts.p3[0] >= 2
    ]
    if len(selected) < max(min_vehicles, 2):
        raise InvalidParameterError(
            "fleet",
            len(selected),
            f"has fewer than {max(min_vehicles, 2)} vehicles of {min_trips} or more trips",
        )
    streams = [np.random.default_rng(child) for child in np.random.SeedSequence(seed).spawn(2)]
    values = h0_estimates(space, selected, streams[0])
    mean, standard_error = _mean_and_error(values)
    if not (mean > 0.0 and standard_error > 0.0):
        # Every estimate alike (vehicles that never erred estimate 0 exactly), or a mean the
        # bias correction took to 0 or below: nothing to measure a price against.
        raise InvalidParameterError(
            "fleet", (mean, standard_error), "has no spread or no positive mean h0 to measure"
        )
    low, high = _bootstrap_t(values, streams[1])
    return FleetMeanH0(
        mean=mean,
        standard_error=standard_error,
        low=low,
        high=high,
        n_vehicles=int(values.size),
        min_trips=min_trips,
    )


def _mean_and_error(values: NDArray[np.float64]) -> tuple[float, float]:
    return float(values.mean()), float(values.std(ddof=1) / math.sqrt(values.size))


def _bootstrap_t(values: NDArray[np.float64], rng: np.random.Generator) -> tuple[float, float]:
    """The bootstrap-t interval of the mean at `LEVEL`: the mean less the resampled
    studentised means' quantiles times its standard error (Efron and Tibshirani 1993,
    section 12.5), which follows a skewed sample where the normal interval does not."""
    mean, standard_error = _mean_and_error(values)
    # Resampled a block at a time, so that a fleet of many vehicles holds at most about
    # _RESAMPLED_VALUES of them at once, not INTERVAL_RESAMPLES times its size.
    block = max(1, _RESAMPLED_VALUES // values.size)
    studentised = np.empty(INTERVAL_RESAMPLES)
    for start in range(0, INTERVAL_RESAMPLES, block):
        count = min(block, INTERVAL_RESAMPLES - start)
        resampled = values[rng.integers(0, values.size, size=(count, values.size))]
        errors = resampled.std(axis=1, ddof=1) / math.sqrt(values.size)
        with np.errstate(divide="ignore", invalid="ignore"):
            studentised[start : start + count] = (resampled.mean(axis=1) - mean) / errors
    # A resample of identical values has no spread: its t is infinite, a true extreme of its
    # tail, and kept (the quantiles take sample values, no interpolation with infinity); only
    # 0 / 0 (such a resample at the mean itself) says nothing and is left out.
    studentised = studentised[~np.isnan(studentised)]
    tail = (1.0 - LEVEL) / 2.0
    lower, upper = np.quantile(studentised, [tail, 1.0 - tail], method="inverted_cdf")
    # h0 is a probability: an end that a thin or lopsided fleet puts outside [0, 1] is cut.
    low = min(max(mean - float(upper) * standard_error, 0.0), mean)
    high = max(min(mean - float(lower) * standard_error, 1.0), mean)
    return low, high
