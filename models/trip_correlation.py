"""Trials discounted for a between-trip correlation (docs/model.md, section 10, "Between-trip
dispersion").

With a trip random effect, the trials of one trip are correlated: two of them, rho. The
successes k_t of a trip of n_t trials then have Var k_t = n_t p q (1 + (n_t - 1) rho), so the
trip carries the information of n_t / (1 + (n_t - 1) rho) independent trials (its design
effect). A vehicle's trials are discounted by one factor for all of its trips, Kish's design
effect for clusters of unequal size (Kish 1965),

    T_eff = T / (1 + (S2 / T - 1) rho),     S2 / T = sum n_t^2 / sum n_t,

exact for trips of equal size, and its successes by the same factor, so that the part's
estimate k / T is unchanged and only its weight falls. Trials that came as counts without
trips (a state-counts upload) are taken to come in trips of the fleet's size, its pooled
S2 / T. With rho = 0 nothing changes: the counts are returned as they are.
"""

from __future__ import annotations

from dataclasses import dataclass

from models.errors import InvalidParameterError


@dataclass(frozen=True, slots=True)
class TripTrials:
    """How a vehicle's trials of one part fall into its recorded trips: their sum T and the
    sum of their squares S2 (0 and 0 without recorded trips)."""

    trials: int
    squares: int

    def __post_init__(self) -> None:
        if self.trials < 0 or self.squares < self.trials or self.squares > self.trials**2:
            raise InvalidParameterError(
                "squares", self.squares, f"must lie in trials..trials^2 ({self.trials})"
            )

    def without_trips(self, trials: int) -> int:
        """Of a vehicle's `trials` of the part, those not in its recorded trips (state
        counts)."""
        return trials - min(self.trials, trials)


NO_TRIPS = TripTrials(0, 0)


@dataclass(frozen=True, slots=True)
class PartCorrelation:
    """The correlation rho of two trials of one trip that a fleet prior prices a part with,
    and the trials per trip (the fleet's pooled S2 / T) assumed for trials without trips."""

    rho: float = 0.0
    trials_per_trip: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.rho <= 1.0:
            raise InvalidParameterError("rho", self.rho, "must lie in [0, 1]")
        if not self.trials_per_trip >= 1.0:
            raise InvalidParameterError("trials_per_trip", self.trials_per_trip, "must be >= 1")

    def effective_trials(self, trials: int, recorded: TripTrials = NO_TRIPS) -> float:
        """The independent trials that `trials` are worth, `recorded.trials` of them in
        recorded trips of sizes summarised by `recorded` and the rest in trips of the fleet's
        size."""
        if trials < 0:
            raise InvalidParameterError("trials", trials, "must be >= 0")
        if self.rho == 0.0:
            return float(trials)
        rest = recorded.without_trips(trials)
        in_trips = trials - rest
        effective = rest / (1.0 + (self.trials_per_trip - 1.0) * self.rho)
        if in_trips:
            effective += in_trips / (1.0 + (recorded.squares / recorded.trials - 1.0) * self.rho)
        return effective

    def effective_counts(
        self, successes: int, trials: int, recorded: TripTrials = NO_TRIPS
    ) -> tuple[float, float]:
        """(successes, trials) discounted by the same factor: the estimate is unchanged, its
        weight falls. With rho = 0, the counts as they are."""
        if self.rho == 0.0 or trials == 0:
            return float(successes), float(trials)
        effective = self.effective_trials(trials, recorded)
        return successes * (effective / trials), effective


#: No between-trip correlation.
INDEPENDENT = PartCorrelation()
