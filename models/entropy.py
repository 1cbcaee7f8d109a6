"""Risk entropy H(TTA) = E[TTA] (eq. 5) and the Shannon entropy of the state occupancy.

The occupancy of a trip from state 0 is the expected number of visits to each state 0..D (row 0
of the fundamental matrix, from the exit solver's O(D) elimination, never an inverse) plus
h(0) for the crash state, normalised to a distribution pi. Each state stands for one TTA value:
its interval midpoint for 1..D, -detect for state 0 (its interval is unbounded, so E[TTA] would
be -inf) and -deadline / 2 for the crash state. Then

    H(TTA) = sum_i pi_i TTA_i  (seconds, <= 0)    and    H(pi) = -sum_i pi_i log2 pi_i  (bits).

For data, pi is the empirical occupancy of the transition counts: the transitions out of each
state 0..D (each a visit whose successor was seen) and the crash events for D+1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import special

from models.counts import TransitionCounts
from models.errors import InvalidParameterError
from models.exit import ExitAnalysis
from models.states import StateSpace


@dataclass(frozen=True, slots=True)
class RiskEntropy:
    """E[TTA] and the Shannon entropy of an occupancy distribution over states 0..D+1."""

    occupancy: NDArray[np.float64]
    """pi over states 0..D+1, summing to 1."""
    risk_entropy_s: float
    """H(TTA) = E[TTA] in seconds (eq. 5)."""
    shannon_entropy_bits: float
    """-sum pi log2 pi."""


def occupancy_entropy(space: StateSpace, weights: NDArray[np.float64]) -> RiskEntropy:
    """Risk and Shannon entropy of non-negative occupancy weights over states 0..D+1."""
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (space.n_intervals + 2,):
        raise InvalidParameterError(
            "occupancy", w.shape, f"needs one weight per state 0..{space.crash_state}"
        )
    total = float(w.sum())
    if not (np.all(w >= 0.0) and np.isfinite(total) and total > 0.0):
        raise InvalidParameterError(
            "occupancy", total, "weights must be finite, >= 0 and not all zero"
        )
    pi = w / total
    pi.flags.writeable = False
    expected_tta = float(np.dot(pi, space.tta_values_s))
    shannon = float(-np.sum(special.xlogy(pi, pi)) / np.log(2.0))
    return RiskEntropy(occupancy=pi, risk_entropy_s=expected_tta, shannon_entropy_bits=shannon)


def model_risk_entropy(space: StateSpace, analysis: ExitAnalysis) -> RiskEntropy:
    """Risk entropy of the chain: expected visits per trip from 0, and h(0) for the crash.

    Raises `InvalidParameterError` when a trip from state 0 may never end (infinite visits).
    """
    weights = np.array(analysis.expected_visits[: space.crash_state + 1])
    if not np.all(np.isfinite(weights)):
        state = int(np.flatnonzero(~np.isfinite(weights))[0])
        raise InvalidParameterError(
            "expected_visits",
            float(weights[state]),
            f"a trip from state 0 may never end (state {state} is visited forever), "
            "so the occupancy is not a distribution",
        )
    return occupancy_entropy(space, weights)


def empirical_risk_entropy(counts: TransitionCounts) -> RiskEntropy:
    """Risk entropy of the data: transitions out of each state 0..D, crash events for D+1."""
    crash = counts.space.crash_state
    weights = counts.matrix[:crash].sum(axis=1).astype(np.float64)
    weights = np.append(weights, float(counts.matrix[:, crash].sum()))
    return occupancy_entropy(counts.space, weights)
