"""Efron's penalised log-spline g-model on a tensor grid (docs/model.md, section 10).

The prior's log-density over the grid's two coordinates (u, v) is a tensor cubic B-spline,
log g(u, v) = sum_pq C_pq B_p(u) B_q(v) - log norm, so its weights on the grid are
softmax(Q vec C) (Efron 2016) and it is defined between the grid points too (a local grid
evaluates it exactly there). C maximises the marginal log-likelihood of the units minus
lambda times the squared second differences of C along both axes (a P-spline penalty: it
pulls log g toward a plane, not toward the uniform); lambda is chosen from a ladder by the
held-out marginal log-likelihood of five folds, since the in-sample one always prefers the
least smoothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate, optimize, special

from models.errors import InvalidParameterError

#: B-splines per axis.
BASIS_PER_AXIS = 12
#: The penalties tried, per unit (the penalty is lambda n times the squared differences).
PENALTY_LADDER = (1e-5, 1e-4, 1e-3, 1e-2, 1e-1)
#: Folds of the held-out choice of the penalty.
FOLDS = 5
_DEGREE = 3


@dataclass(frozen=True, slots=True)
class LogSpline:
    """A tensor cubic B-spline log-density on the box [u_low, u_high] x [v_low, v_high]."""

    u_knots: NDArray[np.float64]
    v_knots: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    """C, BASIS_PER_AXIS x BASIS_PER_AXIS."""
    penalty: float
    """The lambda chosen (per unit)."""

    def log_density(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unnormalised log g on the tensor of the axes u and v (len(u) x len(v))."""
        values: NDArray[np.float64] = (
            _design(u, self.u_knots) @ self.coefficients @ _design(v, self.v_knots).T
        )
        return values


def _knots(low: float, high: float) -> NDArray[np.float64]:
    inner = np.linspace(low, high, BASIS_PER_AXIS - _DEGREE + 1)
    return np.concatenate(([low] * _DEGREE, inner, [high] * _DEGREE))


def _design(x: NDArray[np.float64], knots: NDArray[np.float64]) -> NDArray[np.float64]:
    clipped = np.clip(x, knots[0], knots[-1])
    matrix = interpolate.BSpline.design_matrix(clipped, knots, _DEGREE).toarray()
    return np.asarray(matrix, dtype=np.float64)


def _difference_penalty() -> NDArray[np.float64]:
    d2 = np.diff(np.eye(BASIS_PER_AXIS), n=2, axis=0)
    penalty: NDArray[np.float64] = d2.T @ d2
    return penalty


def fit_log_spline(
    u: NDArray[np.float64],
    v: NDArray[np.float64],
    likelihoods: NDArray[np.float64],
    *,
    penalties: tuple[float, ...] = PENALTY_LADDER,
    seed: int = 0,
) -> LogSpline:
    """The penalised log-spline prior over the tensor grid of axes u, v from the units'
    likelihoods there (n x len(u) x len(v), each row scaled as the caller likes), its
    penalty chosen by `FOLDS`-fold held-out marginal likelihood (folds drawn with `seed`)."""
    if likelihoods.shape[1:] != (u.size, v.size):
        raise InvalidParameterError(
            "likelihoods", likelihoods.shape, f"must be n x {u.size} x {v.size}"
        )
    if not penalties or min(penalties) <= 0.0:
        raise InvalidParameterError("penalties", penalties, "must be a non-empty list of > 0")
    bu = _design(u, _knots(float(u[0]), float(u[-1])))
    bv = _design(v, _knots(float(v[0]), float(v[-1])))
    flat = likelihoods.reshape(likelihoods.shape[0], -1)
    folds = np.random.default_rng(seed).permutation(flat.shape[0]) % FOLDS
    held_out = []
    for penalty in penalties:
        score = 0.0
        for fold in range(FOLDS):
            coefficients = _fit(bu, bv, flat[folds != fold], penalty)
            weights = _weights(bu, bv, coefficients)
            score += float(np.sum(np.log(flat[folds == fold] @ weights)))
        held_out.append(score)
    best = penalties[int(np.argmax(held_out))]
    return LogSpline(
        u_knots=_knots(float(u[0]), float(u[-1])),
        v_knots=_knots(float(v[0]), float(v[-1])),
        coefficients=_fit(bu, bv, flat, best),
        penalty=best,
    )


def _weights(
    bu: NDArray[np.float64], bv: NDArray[np.float64], coefficients: NDArray[np.float64]
) -> NDArray[np.float64]:
    weights: NDArray[np.float64] = special.softmax((bu @ coefficients @ bv.T).ravel())
    return weights


def _fit(
    bu: NDArray[np.float64], bv: NDArray[np.float64], flat: NDArray[np.float64], penalty: float
) -> NDArray[np.float64]:
    """C maximising sum_i log((L w(C))_i) - penalty n (|D C|^2 + |C D^T|^2) / 2 by L-BFGS,
    with the gradient Q^T (sum_i posterior_i - n w) in closed form."""
    n = flat.shape[0]
    shape = (bu.shape[1], bv.shape[1])
    r = _difference_penalty()

    def negative(vector: NDArray[np.float64]) -> tuple[float, NDArray[np.float64]]:
        c = vector.reshape(shape)
        weights = _weights(bu, bv, c)
        marginal = flat @ weights
        rough = float(np.sum(c * (r @ c)) + np.sum(c * (c @ r)))
        value = -float(np.sum(np.log(marginal))) + 0.5 * penalty * n * rough
        posterior_sum = weights * (flat.T @ (1.0 / marginal))
        residual = (posterior_sum - n * weights).reshape(bu.shape[0], bv.shape[0])
        gradient = -(bu.T @ residual @ bv) + penalty * n * (r @ c + c @ r)
        return value, gradient.ravel()

    result = optimize.minimize(
        negative,
        np.zeros(shape[0] * shape[1]),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": 2000, "gtol": 1e-8},
    )
    coefficients: NDArray[np.float64] = result.x.reshape(shape)
    return coefficients
