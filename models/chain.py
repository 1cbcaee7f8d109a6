"""The risk chain of eq. 10-11 over states 0..D+1 and the terminal state T = D+2.

With gamma = alpha + beta:

    row 0                 stay p1, to 1 p2, to T p3
    rows 1..c-1 (tension) to i-1 alpha, stay beta, to i+1 1-gamma
    row c (conflict)      to c-1 gamma/2, stay 1-gamma, to c+1 gamma/2
    rows c+1..D (relax.)  to i-1 1-gamma, stay beta, to i+1 alpha
    rows D+1, T           absorbing

with p1 = (1-p3) p0(k) and p2 = (1-p3)(1-p0(k)). On 0..D the chain is a birth-death chain whose
only exits are 0 -> T and D -> D+1, so it is kept as two bands (`up`, `down`); the dense matrix
is built only on request.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.errors import InvalidParameterError
from models.states import StateSpace

#: Rows of a transition matrix must sum to 1 within this (docs/model.md, section 4).
ROW_SUM_TOLERANCE = 1e-12


def require_probability(name: str, value: float) -> float:
    """`value` as a float, or an InvalidParameterError naming `name` unless it is a finite
    probability in [0, 1]."""
    value = float(value)
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise InvalidParameterError(name, value, "must be a probability in [0, 1]")
    return value


@dataclass(frozen=True, slots=True)
class RiskChain:
    """The extended transition matrix ED of eq. 11, validated.

    Build it with `RiskChain.from_parameters`. `up[i]` and `down[i]` (i = 0..D) are the
    probabilities of moving from i to i+1 and to i-1, where "i-1" of state 0 is the terminal
    state and "i+1" of state D is the crash state.
    """

    space: StateSpace
    alpha: float
    beta: float
    p1: float
    p2: float
    p3: float
    up: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    down: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    stay: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        alpha = require_probability("alpha", self.alpha)
        beta = require_probability("beta", self.beta)
        gamma = alpha + beta
        if gamma > 1.0 + ROW_SUM_TOLERANCE:
            raise InvalidParameterError(
                "beta", beta, f"alpha + beta = {gamma!r} exceeds 1 (alpha = {alpha!r})"
            )
        p1 = require_probability("p1", self.p1)
        p2 = require_probability("p2", self.p2)
        p3 = require_probability("p3", self.p3)
        if abs(p1 + p2 + p3 - 1.0) > ROW_SUM_TOLERANCE:
            raise InvalidParameterError(
                "p3", p3, f"row 0 sums to p1 + p2 + p3 = {p1 + p2 + p3!r}, not 1"
            )
        up, down, stay = chain_bands(self.space, alpha, beta, p1, p2, p3)
        for band in (up, down, stay):
            band.flags.writeable = False
        object.__setattr__(self, "up", up)
        object.__setattr__(self, "down", down)
        object.__setattr__(self, "stay", stay)

    @classmethod
    def from_parameters(
        cls,
        space: StateSpace,
        *,
        alpha: float,
        beta: float,
        p3: float,
        p0: float | None = None,
        p1: float | None = None,
        p2: float | None = None,
    ) -> RiskChain:
        """Chain from alpha, beta, p3 and either p0 (free-driving probability) or p1 and p2."""
        p3 = require_probability("p3", p3)
        if p0 is not None:
            if p1 is not None or p2 is not None:
                raise InvalidParameterError("p0", p0, "give either p0 or p1 and p2, not both")
            p1, p2 = row0_probabilities(require_probability("p0", p0), p3)
        elif p1 is None or p2 is None:
            raise InvalidParameterError("p0", None, "give p0, or both p1 and p2")
        return cls(space=space, alpha=alpha, beta=beta, p1=p1, p2=p2, p3=p3)

    @property
    def gamma(self) -> float:
        """gamma = alpha + beta."""
        return self.alpha + self.beta

    @property
    def p0(self) -> float:
        """P(stay in free driving | the trip goes on) = p1 / (p1 + p2); NaN when p3 = 1."""
        moving = self.p1 + self.p2
        return self.p1 / moving if moving > 0.0 else math.nan

    def transition_matrix(self) -> NDArray[np.float64]:
        """The (D+3) x (D+3) matrix ED of eq. 11, terminal state last."""
        D = self.space.n_intervals
        n = self.space.n_states
        matrix = np.zeros((n, n))
        rows = np.arange(D + 1)
        matrix[rows, rows] = self.stay
        matrix[rows, rows + 1] = self.up
        matrix[rows[1:], rows[1:] - 1] = self.down[1:]
        matrix[0, self.space.terminal_state] = self.down[0]
        matrix[D + 1, D + 1] = 1.0
        matrix[D + 2, D + 2] = 1.0
        validate_transition_matrix(matrix)
        return matrix


#: A probability, or an array of them (`row0_probabilities` takes either).
Probability = TypeVar("Probability", float, NDArray[np.float64])


def row0_probabilities(p0: Probability, p3: Probability) -> tuple[Probability, Probability]:
    """(p1, p2) of row 0: p1 = (1 - p3) p0(k) stays in free driving, p2 = (1 - p3)(1 - p0(k))
    moves to state 1 (eq. 10)."""
    return (1.0 - p3) * p0, (1.0 - p3) * (1.0 - p0)


def chain_bands(
    space: StateSpace,
    alpha: ArrayLike,
    beta: ArrayLike,
    p1: ArrayLike,
    p2: ArrayLike,
    p3: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The bands (up, down, stay) over states 0..D of eq. 11, for parameters that broadcast
    together (shape S): arrays of shape S + (D + 1,). `RiskChain` builds its own with this;
    the parameters are not checked here."""
    alpha, beta, p1, p2, p3 = np.broadcast_arrays(
        *(np.asarray(value, dtype=np.float64) for value in (alpha, beta, p1, p2, p3))
    )
    gamma = alpha + beta
    keep = np.maximum(0.0, 1.0 - gamma)
    D, c = space.n_intervals, space.conflict_state
    shape = (*alpha.shape, D + 1)
    up, down, stay = np.empty(shape), np.empty(shape), np.empty(shape)
    for band, row0, tension, conflict, relaxation in (
        (up, p2, keep, 0.5 * gamma, alpha),
        (down, p3, alpha, 0.5 * gamma, keep),
        (stay, p1, beta, keep, beta),
    ):
        band[..., 0] = row0
        band[..., 1:c] = tension[..., None]
        band[..., c] = conflict
        band[..., c + 1 :] = relaxation[..., None]
    return up, down, stay


def chain_log_ratios(space: StateSpace, alpha: ArrayLike, beta: ArrayLike) -> NDArray[np.float64]:
    """log(down_i / up_i) over rows 1..D of eq. 11, for alpha and beta that broadcast
    together (shape S): an array of shape S + (D,) with

        tension rows 1..c-1: log(alpha / (1 - gamma)),  row c: 0,
        relaxation rows c+1..D: log((1 - gamma) / alpha),

    +inf where up_i = 0 (the row is never left toward the crash) and -inf where down_i = 0
    only. The log-ratios of `chain_bands`' rows (a test checks they agree) with two
    logarithms per parameter point instead of two per row, for `models.exit.log_ruin_sum`
    over many (alpha, beta); the parameters are not checked here."""
    alpha_arr, beta_arr = np.broadcast_arrays(
        np.asarray(alpha, dtype=np.float64), np.asarray(beta, dtype=np.float64)
    )
    tension, conflict, relaxation = row_log_ratios(alpha_arr, beta_arr)
    D, c = space.n_intervals, space.conflict_state
    # Built state-first and returned as a view with the state last: the layout in which
    # log_ruin_sum's steps are contiguous vector operations.
    ratios = np.empty((D, *alpha_arr.shape))
    ratios[: c - 1] = tension
    ratios[c - 1] = conflict
    ratios[c:] = relaxation
    return np.moveaxis(ratios, 0, -1)


def row_log_ratios(
    alpha: NDArray[np.float64], beta: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """log(down / up) of a tension, the conflict and a relaxation row of eq. 11 at alpha and
    beta of one shape: log(alpha / (1 - gamma)), 0 and log((1 - gamma) / alpha), +inf where
    up = 0 and -inf where down = 0 only. The one rule `chain_log_ratios` (a value per point)
    and `families.per_state_log_ratios` (a value per point and row) place in their rows."""
    gamma = alpha + beta
    keep = np.maximum(0.0, 1.0 - gamma)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_alpha, log_keep = np.log(alpha), np.log(keep)
        tension = np.where(keep == 0.0, np.inf, log_alpha - log_keep)
        relaxation = np.where(alpha == 0.0, np.inf, log_keep - log_alpha)
    conflict = np.where(gamma == 0.0, np.inf, 0.0)
    return tension, conflict, relaxation


def validate_transition_matrix(matrix: NDArray[np.float64]) -> None:
    """Raise unless `matrix` is square with entries in [0, 1] and rows summing to 1 (1e-12)."""
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1]:
        raise InvalidParameterError("transition_matrix", matrix.shape, "must be square")
    bad = np.argwhere(~((matrix >= 0.0) & (matrix <= 1.0)))
    if bad.size:
        i, j = (int(v) for v in bad[0])
        raise InvalidParameterError(
            f"transition_matrix[{i}][{j}]", float(matrix[i, j]), "must lie in [0, 1]"
        )
    sums = matrix.sum(axis=1)
    off = np.flatnonzero(np.abs(sums - 1.0) > ROW_SUM_TOLERANCE)
    if off.size:
        i = int(off[0])
        raise InvalidParameterError(
            f"transition_matrix[{i}]", float(sums[i]), "row must sum to 1 within 1e-12"
        )
