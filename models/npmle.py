"""The Kiefer-Wolfowitz NPMLE of mixture weights on a fixed grid (docs/model.md, section 10),
by mixSQP (Kim, Carbonetto, Stephens and Anitescu 2020).

With L_ij the likelihood of unit i at grid point j, the weights w maximise the mixture's
log-likelihood sum_i log(sum_j L_ij w_j) over the simplex. mixSQP drops the simplex for

    minimise  f(x) = -(1/n) sum_i log((L x)_i) + sum_j x_j  over x >= 0,

whose minimiser sums to 1 (scaling x by c changes f by -log c + (c - 1) sum x), and takes
sequential quadratic steps: the QP of f's gradient and Hessian (1/n) L^T diag(1/(Lx)^2) L
over x + p >= 0, solved by an active-set method from the current support (the NPMLE is
sparse: a few dozen atoms), then a backtracking line search. The optimality gap is the
Kiefer-Wolfowitz condition: at the optimum (1/n) sum_i L_ij / (L w)_i <= 1 at every j, with
equality on the support; the solve stops when its maximum over j is within `gap` of 1.
Each row of L may be scaled by any positive constant (each unit's likelihood only matters
up to one), so callers pass exp(log L_i - max_j log L_ij).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.errors import InvalidParameterError

#: The optimality gap a solve reaches by default: max_j mean_i L_ij / (L w)_i <= 1 + it.
DEFAULT_GAP = 1e-8
#: Weights below this share of the largest are not in the QP's starting support.
_ZERO = 1e-14
#: The largest support the QP starts from (beyond it, it starts from y = 0).
_WARM_SUPPORT = 200
#: The QP's optimality tolerance on its gradient (which is O(1): f's gradient is 1 - ...).
_QP_TOLERANCE = 1e-12


@dataclass(frozen=True, slots=True)
class NpmleFit:
    """Mixture weights on a grid and how close to optimal they are."""

    weights: NDArray[np.float64]
    """w_j >= 0 summing to 1, one per grid point."""
    gap: float
    """max_j (1/n) sum_i L_ij / (L w)_i - 1: the Kiefer-Wolfowitz optimality gap (0 at the
    optimum; negative values are rounding)."""
    log_likelihood: float
    """sum_i log((L w)_i) of the likelihoods as passed (row scalings included)."""
    iterations: int
    """SQP steps taken."""


def optimality_gap(likelihoods: NDArray[np.float64], weights: NDArray[np.float64]) -> float:
    """max_j (1/n) sum_i L_ij / (L w)_i - 1 for weights w summing to 1."""
    marginal = likelihoods @ weights
    return float(np.max(likelihoods.T @ (1.0 / marginal)) / likelihoods.shape[0] - 1.0)


def fit_npmle(
    likelihoods: ArrayLike, *, gap: float = DEFAULT_GAP, max_iterations: int = 200
) -> NpmleFit:
    """The NPMLE of the mixture weights of an n x m likelihood matrix by mixSQP, to an
    optimality gap of `gap`; an InvalidParameterError if a row is all zero (a unit no grid
    point explains) or the gap is not reached within `max_iterations` steps."""
    lik = np.ascontiguousarray(likelihoods, dtype=np.float64)
    if lik.ndim != 2 or lik.size == 0:
        raise InvalidParameterError("likelihoods", lik.shape, "must be a non-empty n x m matrix")
    if not (np.all(np.isfinite(lik)) and np.all(lik >= 0.0)):
        raise InvalidParameterError("likelihoods", "...", "must be finite and >= 0")
    empty = np.flatnonzero(lik.max(axis=1) <= 0.0)
    if empty.size:
        raise InvalidParameterError(
            f"likelihoods[{int(empty[0])}]", 0.0, "is zero at every grid point"
        )
    if not gap > 0.0:
        raise InvalidParameterError("gap", gap, "must be > 0")
    n, m = lik.shape
    x = np.full(m, 1.0 / m)
    steps = 0
    for _ in range(max_iterations + 1):
        marginal = lik @ x
        scaled = lik / marginal[:, None]  # the rows of (1/sqrt n) A, A = diag(1/Lx) L
        gradient = 1.0 - scaled.sum(axis=0) / n
        if -float(gradient.min()) <= gap:
            break
        steps += 1
        target = _nonnegative_qp(scaled / np.sqrt(n), gradient, x)
        x = _line_search(lik, x, target - x, gradient)
        x /= x.sum()
    else:
        raise InvalidParameterError(
            "max_iterations", max_iterations, f"mixSQP did not reach the gap {gap!r}"
        )
    weights = x / x.sum()
    return NpmleFit(
        weights=weights,
        gap=optimality_gap(lik, weights),
        log_likelihood=float(np.sum(np.log(lik @ weights))),
        iterations=steps,
    )


def _objective(lik: NDArray[np.float64], x: NDArray[np.float64]) -> float:
    marginal = lik @ x
    if np.any(marginal <= 0.0):
        return float("inf")
    return float(-np.mean(np.log(marginal)) + x.sum())


def _line_search(
    lik: NDArray[np.float64],
    x: NDArray[np.float64],
    step: NDArray[np.float64],
    gradient: NDArray[np.float64],
) -> NDArray[np.float64]:
    """x + t step for the first t = 1, 1/2, ... with Armijo's sufficient decrease, allowing
    the objective's rounding (near the optimum a full step changes f by less than it)."""
    current, slope = _objective(lik, x), float(gradient @ step)
    rounding = 8 * np.finfo(np.float64).eps * (abs(current) + 1.0)
    t = 1.0
    for _ in range(60):
        candidate = x + t * step
        if _objective(lik, candidate) <= current + 1e-2 * t * slope + rounding:
            return np.maximum(candidate, 0.0)
        t /= 2
    return x


def _nonnegative_qp(
    a: NDArray[np.float64], gradient: NDArray[np.float64], x: NDArray[np.float64]
) -> NDArray[np.float64]:
    """argmin over y >= 0 of 1/2 (y - x)^T H (y - x) + g^T (y - x), H = a^T a, by the
    active-set method of Lawson and Hanson: from the support of x when it is small (after the
    first steps), else from y = 0, adding the most violated coordinate at a time. The Hessian
    is formed only on the free set, with a ridge of 1e-10 of its diagonal so that the
    restricted solve stays defined where H is rank-deficient (more grid points than units)."""
    c = gradient - a.T @ (a @ x)  # the linear term in y
    free = x > _ZERO * x.max()
    if np.count_nonzero(free) > _WARM_SUPPORT:
        free[:] = False
    y = np.where(free, x, 0.0)
    for _ in range(8 * x.size):
        y = _restricted_solve(a, c, y, free)
        # The QP's gradient at y, as g + H (y - x): in that form it is O(1) near the
        # optimum, where H x and c are large and nearly cancel.
        dual = gradient + a.T @ (a @ (y - x))
        dual[free] = np.inf
        j = int(np.argmin(dual))
        if dual[j] >= -_QP_TOLERANCE:
            break
        free[j] = True
    return y


def _restricted_solve(
    a: NDArray[np.float64], c: NDArray[np.float64], y: NDArray[np.float64], free: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Lawson and Hanson's inner loop: the QP's minimiser on the free set (the others held
    at 0), stepping back from y toward it and freeing no coordinate that would go negative;
    `free` is updated in place."""
    while free.any():
        index = np.flatnonzero(free)
        block = a[:, index]
        hessian = block.T @ block
        diagonal = np.diag_indices_from(hessian)
        hessian[diagonal] = hessian[diagonal] * (1.0 + 1e-10) + 1e-300
        z = np.zeros_like(y)
        z[index] = np.linalg.solve(hessian, -c[index])
        negative = index[z[index] <= 0.0]
        if negative.size == 0:
            return z
        ratios = y[negative] / (y[negative] - z[negative])
        t = float(ratios.min())
        y = y + t * (z - y)
        free &= y > 0.0
        free[negative[np.argmin(ratios)]] = False
        y[~free] = 0.0
    return y
