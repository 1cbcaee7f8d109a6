"""Between-trip dispersion: whether a part's probability varies from trip to trip beyond what the
chain's binomial counts allow, from the moments a vehicle's trip history keeps (docs/model.md,
section 10, "Between-trip dispersion").

Per part, with k_t and n_t its successes and trials in trip t, T = sum n_t and p^ = sum k_t / T,
the statistic is Q = sum_t (k_t - n_t p^)^2. Without dispersion (each k_t binomial(n_t, p)),
with S2 = sum n_t^2 and S3 = sum n_t^3,

    E Q = p q (T - S2 / T),    Var Q ~ 2 p^2 q^2 (S2 - 2 S3 / T + S2^2 / T^2)

(q = 1 - p; the variance from the normal approximation of each k_t, the trace of the squared
quadratic form), and Q is referred to Satterthwaite's scaled chi-square c chi^2_nu with those
two moments (for trips of equal size: (m - 1) degrees of freedom, Pearson's test). With a
trip-level random effect, Var k_t = n_t p q (1 + (n_t - 1) rho), rho the correlation of two
trials of one trip, E Q grows by rho p q [(S2 - T)(1 + S2 / T^2) - 2 (S3 - S2) / T]; rho is
estimated by the method of moments, for a vehicle or over a fleet at once. A vehicle's trials
are then worth T / (1 + (S2 / T - 1) rho) independent ones (the design effect of its trips,
`models.trip_correlation`), and a fleet prior prices with its fleet's rho where the pooled
test rejects (`fleet_correlation`).

p3 has no such test: each trip ends once, so its successes per trip are not binomial draws.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction

from scipy import special

from models.credibility import PARTS
from models.trip_correlation import PartCorrelation, TripTrials
from models.trip_history import PartMoments

#: The parts whose between-trip dispersion is measured (p3's successes are one per trip).
DISPERSION_PARTS = ("gamma", "theta", "p0")
#: A fleet prior prices a part with its fleet's rho only where the pooled test's p-value is
#: below this; else rho = 0 (the chain's independent trials).
REJECT_AT = 0.01


@dataclass(frozen=True, slots=True)
class Dispersion:
    """A part's between-trip dispersion over one vehicle's trips, or over a fleet's."""

    statistic: float
    """Q / c: Q on the chi-square scale of `degrees_of_freedom`."""
    degrees_of_freedom: float
    """Satterthwaite's nu = 2 E[Q]^2 / Var Q (m - 1 for m trips of equal size)."""
    p_value: float
    """P(chi^2_nu >= statistic): small when the trips differ more than binomial counts do."""
    ratio: float
    """Q / E[Q]: 1 without between-trip variation, about 1 + (n - 1) rho with it."""
    rho: float
    """The method-of-moments correlation of two trials of one trip, clipped to [0, 1]."""
    vehicles: int
    """The vehicles whose trips it was measured on (1 for a vehicle's own)."""


@dataclass(frozen=True, slots=True)
class _Moments:
    """Q, its mean and variance without dispersion, and E[Q]'s growth per unit of rho."""

    q: float
    mean: float
    variance: float
    per_rho: float


def _moments(moments: PartMoments) -> _Moments | None:
    """None where the part says nothing of dispersion: fewer than two trips' trials, or a p^ of
    0 or 1 (every trial alike)."""
    total, successes = moments.sum_n, moments.sum_k
    if total == 0 or successes in (0, total) or moments.sum_n2 == total**2:
        return None  # no trials, all alike, or all in one trip
    # Q exactly, in integers over T^2: its terms cancel to a small part of sum k^2.
    q = Fraction(
        moments.sum_k2 * total**2
        - 2 * successes * total * moments.sum_kn
        + successes**2 * moments.sum_n2,
        total**2,
    )
    p = Fraction(successes, total)
    pq = float(p * (1 - p))
    t, s2, s3 = Fraction(total), Fraction(moments.sum_n2), Fraction(moments.sum_n3)
    mean = pq * float(t - s2 / t)
    variance = 2.0 * pq**2 * float(s2 - 2 * s3 / t + s2**2 / t**2)
    per_rho = pq * float((s2 - t) * (1 + s2 / t**2) - 2 * (s3 - s2) / t)
    return _Moments(q=float(q), mean=mean, variance=variance, per_rho=per_rho)


def _dispersion(parts: Sequence[_Moments]) -> Dispersion:
    q = sum(part.q for part in parts)
    mean = sum(part.mean for part in parts)
    variance = sum(part.variance for part in parts)
    per_rho = sum(part.per_rho for part in parts)
    scale = variance / (2.0 * mean)
    degrees_of_freedom = 2.0 * mean**2 / variance
    statistic = q / scale
    rho = (q - mean) / per_rho if per_rho > 0.0 else 0.0
    return Dispersion(
        statistic=statistic,
        degrees_of_freedom=degrees_of_freedom,
        p_value=float(special.chdtrc(degrees_of_freedom, statistic)),
        ratio=q / mean,
        rho=min(max(rho, 0.0), 1.0),
        vehicles=len(parts),
    )


def vehicle_dispersion(moments: PartMoments) -> Dispersion | None:
    """A part's dispersion over one vehicle's trips (None: its trips say nothing of it, see
    `_moments`)."""
    found = _moments(moments)
    return None if found is None else _dispersion([found])


def fleet_dispersion(vehicles: Sequence[PartMoments]) -> Dispersion | None:
    """A part's dispersion over a fleet: each vehicle about its own p^, the statistics and
    their moments summed (the pooled test), and one rho for all (None: no vehicle's trips say
    anything of it)."""
    found = [part for part in map(_moments, vehicles) if part is not None]
    return _dispersion(found) if found else None


def fleet_correlation(vehicles: Sequence[Sequence[PartMoments]]) -> dict[str, PartCorrelation]:
    """The between-trip correlation a fleet prior prices each part with, from its vehicles'
    moments (each in `PARTS` order): the fleet's method-of-moments rho where its pooled test
    rejects at `REJECT_AT`, with the fleet's trials per trip (pooled S2 / T, what trials
    without trips are taken to come in); parts where it does not reject are left out
    (rho = 0)."""
    correlation: dict[str, PartCorrelation] = {}
    for name in DISPERSION_PARTS:
        index = PARTS.index(name)
        parts = [moments[index] for moments in vehicles]
        found = fleet_dispersion(parts)
        if found is None or found.p_value >= REJECT_AT or found.rho == 0.0:
            continue
        trials = sum(part.sum_n for part in parts)
        squares = sum(part.sum_n2 for part in parts)
        correlation[name] = PartCorrelation(rho=found.rho, trials_per_trip=squares / trials)
    return correlation


def trip_trials(moments: Sequence[PartMoments]) -> dict[str, TripTrials]:
    """Each part's trials in a vehicle's recorded trips and the sum of their squares, from its
    moments (`PARTS` order)."""
    return {
        name: TripTrials(part.sum_n, part.sum_n2) for name, part in zip(PARTS, moments, strict=True)
    }
