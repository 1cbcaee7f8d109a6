"""Efron's penalised log-spline g-model on a tensor grid (docs/model.md, section 10).

The prior's log-density over the grid's two coordinates (u, v) is a tensor cubic B-spline,
log g(u, v) = sum_pq C_pq B_p(u) B_q(v) - log norm, so its weights on the grid are
softmax(Q vec C) (Efron 2016) and it is defined between the grid points too (a local grid
evaluates it exactly there). C maximises the marginal log-likelihood of the units minus
lambda n / 2 times the squared differences of order `DIFFERENCE_ORDER` of C along both axes
(a P-spline penalty, Eilers and Marx 1996: with third differences it pulls log g toward a
quadratic, a Gaussian-tailed shape, so that where the data are silent, near the box's
edges, the density falls instead of running on linearly as under second differences).

Every unit's likelihood on the tensor grid is an outer product a_i(u) b_i(v) (binomials in
gamma and in theta), so the marginal likelihoods, the gradient and the exact Hessian of the
objective in C are a few matrix products of n x |u| and n x |v| factors; C is found by
a trust-region Newton method from a Gaussian start, each penalty's fit starting from the
previous one's. The basis size and lambda are chosen jointly, from `BASIS_SIZES` x
`PENALTY_LADDER`, by the leave-one-out marginal log-likelihood, approximated to first order
(one Newton step from the full fit per unit left out: sum_i log m_i - s_i^T H^-1 s_i, s_i
the unit's score and H the penalised objective's Hessian; Stone 1977, Rad and Maleki
2020): the in-sample likelihood always prefers the least smoothing and the richest basis.
Large fleets make that choice on a seeded subsample of `CHOICE_UNITS` units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate, optimize, special

from models.errors import InvalidParameterError

#: B-splines per axis tried.
BASIS_SIZES = (8, 12, 16)
#: The penalties tried, per unit (the penalty is lambda n / 2 times the squared differences),
#: from the most smoothing to the least (each fit starts from the previous one).
PENALTY_LADDER = (1e0, 1e-1, 1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7)
#: The order of the differences penalised (3: toward a quadratic log-density).
DIFFERENCE_ORDER = 3
#: At most this many units make the choice of basis and penalty (a seeded subsample).
CHOICE_UNITS = 2_000
_DEGREE = 3
#: The trust-region solve's limits: steps, and the gradient per unit at which it stops.
_MAX_ITERATIONS = 500
_GRADIENT_TOLERANCE = 1e-6
#: A ridge per unit on the Hessian: C's constant, to which the weights are blind.
_RIDGE = 1e-9


@dataclass(frozen=True, slots=True)
class LogSpline:
    """A tensor cubic B-spline log-density on the box [u_low, u_high] x [v_low, v_high]."""

    u_knots: NDArray[np.float64]
    v_knots: NDArray[np.float64]
    coefficients: NDArray[np.float64]
    """C, one row per B-spline in u and one column per B-spline in v."""
    penalty: float
    """The lambda chosen (per unit)."""
    held_out: float = float("nan")
    """The chosen fit's approximate leave-one-out marginal log-likelihood (choice units)."""

    def log_density(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """Unnormalised log g on the tensor of the axes u and v (len(u) x len(v))."""
        values: NDArray[np.float64] = (
            _design(u, self.u_knots) @ self.coefficients @ _design(v, self.v_knots).T
        )
        return values

    @property
    def basis_size(self) -> int:
        """B-splines per axis."""
        return int(self.coefficients.shape[0])


@dataclass(frozen=True, slots=True)
class FactoredUnits:
    """Units whose likelihood on the tensor grid is along_u[i][:, None] * along_v[i][None, :],
    each standing for `multiplicity[i]` identical units."""

    along_u: NDArray[np.float64]
    along_v: NDArray[np.float64]
    multiplicity: NDArray[np.float64]

    def __post_init__(self) -> None:
        n = self.multiplicity.shape[0]
        if self.along_u.shape[0] != n or self.along_v.shape[0] != n or n == 0:
            raise InvalidParameterError(
                "units", (self.along_u.shape, self.along_v.shape), "need one row per unit"
            )

    def subset(self, rows: NDArray[np.int64]) -> FactoredUnits:
        """The units of `rows`."""
        return FactoredUnits(self.along_u[rows], self.along_v[rows], self.multiplicity[rows])

    def subsample(self, size: int, seed: int) -> FactoredUnits:
        """A seeded sample of `size` of the units (counting multiplicity), pooled again."""
        total = int(self.multiplicity.sum())
        if total <= size:
            return self
        expanded = np.repeat(np.arange(self.multiplicity.size), self.multiplicity.astype(int))
        chosen = np.random.default_rng(seed).choice(expanded, size=size, replace=False)
        rows, counts = np.unique(chosen, return_counts=True)
        picked = self.subset(rows)
        return FactoredUnits(picked.along_u, picked.along_v, counts.astype(np.float64))


def _knots(low: float, high: float, size: int) -> NDArray[np.float64]:
    inner = np.linspace(low, high, size - _DEGREE + 1)
    return np.concatenate(([low] * _DEGREE, inner, [high] * _DEGREE))


def _design(x: NDArray[np.float64], knots: NDArray[np.float64]) -> NDArray[np.float64]:
    clipped = np.clip(x, knots[0], knots[-1])
    matrix = interpolate.BSpline.design_matrix(clipped, knots, _DEGREE).toarray()
    return np.asarray(matrix, dtype=np.float64)


def difference_penalty(size: int, order: int = DIFFERENCE_ORDER) -> NDArray[np.float64]:
    """D^T D for the differences of `order` of `size` coefficients."""
    d = np.diff(np.eye(size), n=order, axis=0)
    penalty: NDArray[np.float64] = d.T @ d
    return penalty


@dataclass(frozen=True, slots=True)
class _Problem:
    """The penalised objective's pieces for one basis: the units, the designs on the grid and
    the roughness's Hessian in vec C (row-major)."""

    units: FactoredUnits
    bu: NDArray[np.float64]
    bv: NDArray[np.float64]
    roughness: NDArray[np.float64]

    @classmethod
    def of(
        cls,
        units: FactoredUnits,
        u: NDArray[np.float64],
        v: NDArray[np.float64],
        size: int,
        order: int,
    ) -> _Problem:
        bu = _design(u, _knots(float(u[0]), float(u[-1]), size))
        bv = _design(v, _knots(float(v[0]), float(v[-1]), size))
        r, eye = difference_penalty(size, order), np.eye(size)
        return cls(units, bu, bv, np.kron(r, eye) + np.kron(eye, r))

    @property
    def n(self) -> float:
        return float(self.units.multiplicity.sum())

    def weights(self, c: NDArray[np.float64]) -> NDArray[np.float64]:
        """The grid weights softmax(Q vec C) (|u| x |v|)."""
        eta = self.bu @ c @ self.bv.T
        weights: NDArray[np.float64] = special.softmax(eta.ravel()).reshape(eta.shape)
        return weights

    def evaluate(
        self, c: NDArray[np.float64], penalty: float
    ) -> tuple[float, NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """The penalised objective -sum_i log m_i + lambda n |D C|^2 / 2 at C, its gradient
        and Hessian in vec C, and each unit's score s_i = Q^T (posterior_i - w) (n x K^2)."""
        a, b, mult = self.units.along_u, self.units.along_v, self.units.multiplicity
        size = c.shape[0]
        w = self.weights(c)
        aw = a @ w
        marginal = np.einsum("iv,iv->i", aw, b)
        # r_i = Q^T p_i = Bu^T diag(a_i) W diag(b_i) Bv / m_i, by two products.
        x = a @ (self.bu[:, :, None] * w[:, None, :]).reshape(a.shape[1], -1)
        x = (x.reshape(-1, size, b.shape[1]) * b[:, None, :]).reshape(-1, b.shape[1])
        r = (x @ self.bv).reshape(-1, size * size) / marginal[:, None]
        r_bar = (self.bu.T @ w @ self.bv).ravel()
        scores = r - r_bar[None, :]
        n = float(mult.sum())
        vec = c.ravel()
        value = -float(mult @ np.log(marginal)) + 0.5 * penalty * n * float(
            vec @ self.roughness @ vec
        )
        gradient = -(mult @ scores) + penalty * n * (self.roughness @ vec)
        posterior_sum = w * ((a * (mult / marginal)[:, None]).T @ b)
        curvature = self._weighted_gram(posterior_sum - n * w)
        hessian_ll = curvature - (r * mult[:, None]).T @ r + n * np.outer(r_bar, r_bar)
        hessian = -hessian_ll + penalty * n * self.roughness
        return value, gradient, hessian, scores

    def _weighted_gram(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Q^T diag(vec x) Q for the tensor basis."""
        size = self.bu.shape[1]
        ku = (self.bu[:, :, None] * self.bu[:, None, :]).reshape(self.bu.shape[0], -1)
        kv = (self.bv[:, :, None] * self.bv[:, None, :]).reshape(self.bv.shape[0], -1)
        gram = (ku.T @ x @ kv).reshape(size, size, size, size)
        matrix: NDArray[np.float64] = gram.transpose(0, 2, 1, 3).reshape(size * size, -1)
        return matrix

    def gaussian_start(self, u: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
        """C of the Gaussian log-density (independent axes) with the units' pooled moments
        under flat priors: a cubic B-spline basis holds a quadratic exactly, so this is the
        limit of heavy third-difference smoothing and a start near every fit's bulk."""
        axes = []
        for along, x in ((self.units.along_u, u), (self.units.along_v, v)):
            post = along / along.sum(axis=1, keepdims=True)
            share = self.units.multiplicity / self.units.multiplicity.sum()
            mean = float(share @ (post @ x))
            variance = float(share @ (post @ (x - mean) ** 2))
            axes.append(-0.5 * (x - mean) ** 2 / max(variance, 1e-6))
        cu = np.linalg.lstsq(self.bu, axes[0], rcond=None)[0]
        cv = np.linalg.lstsq(self.bv, axes[1], rcond=None)[0]
        start: NDArray[np.float64] = cu[:, None] + cv[None, :]
        return start

    def value_and_gradient(
        self, vector: NDArray[np.float64], penalty: float
    ) -> tuple[float, NDArray[np.float64]]:
        """The penalised objective and its gradient Q^T (n w - sum_i posterior_i) + the
        penalty's, without the per-unit scores (the optimiser's inner loop)."""
        a, b, mult = self.units.along_u, self.units.along_v, self.units.multiplicity
        size = self.bu.shape[1]
        c = vector.reshape(size, size)
        w = self.weights(c)
        marginal = np.maximum(np.einsum("iv,iv->i", a @ w, b), 1e-300)
        n = float(mult.sum())
        rough = self.roughness @ vector
        value = -float(mult @ np.log(marginal)) + 0.5 * penalty * n * float(vector @ rough)
        posterior_sum = w * ((a * (mult / marginal)[:, None]).T @ b)
        residual = self.bu.T @ (posterior_sum - n * w) @ self.bv
        return value, -residual.ravel() + penalty * n * rough

    def fit(self, start: NDArray[np.float64], penalty: float) -> tuple[NDArray[np.float64], float]:
        """C minimising the penalised objective from `start` (an exact-Hessian trust-region
        Newton method, Conn, Gould and Toint 2000: the objective is not convex in C, and
        its softmax has near-flat directions where plain Newton steps overshoot and
        quasi-Newton ones crawl), and the approximate leave-one-out marginal
        log-likelihood there."""
        shape = start.shape

        def hessian(vector: NDArray[np.float64], penalty: float) -> NDArray[np.float64]:
            return self.evaluate(vector.reshape(shape), penalty)[2] + _RIDGE * self.n * eye

        eye = np.eye(start.size)
        result = optimize.minimize(
            self.value_and_gradient,
            start.ravel(),
            args=(penalty,),
            jac=True,
            hess=hessian,
            method="trust-exact",
            options={"maxiter": _MAX_ITERATIONS, "gtol": _GRADIENT_TOLERANCE * self.n},
        )
        c: NDArray[np.float64] = result.x.reshape(start.shape)
        _, _, curvature, scores = self.evaluate(c, penalty)
        return c, self.held_out(c, curvature, scores)

    def held_out(
        self, c: NDArray[np.float64], hessian: NDArray[np.float64], scores: NDArray[np.float64]
    ) -> float:
        """sum_i mult_i (log m_i - s_i^T H^-1 s_i): leave-one-out to first order."""
        a, b, mult = self.units.along_u, self.units.along_v, self.units.multiplicity
        marginal = np.einsum("iv,iv->i", a @ self.weights(c), b)
        eigen, vectors = np.linalg.eigh(hessian)
        floor = 1e-9 * max(float(eigen.max()), 1.0)
        projected = scores @ vectors
        leverage = (projected**2) @ (1.0 / np.maximum(eigen, floor))
        return float(mult @ (np.log(marginal) - leverage))


def fit_log_spline(
    u: NDArray[np.float64],
    v: NDArray[np.float64],
    units: FactoredUnits,
    *,
    sizes: tuple[int, ...] = BASIS_SIZES,
    penalties: tuple[float, ...] = PENALTY_LADDER,
    order: int = DIFFERENCE_ORDER,
    seed: int = 0,
) -> LogSpline:
    """The penalised log-spline prior over the tensor grid of axes u, v from the units'
    factored likelihoods there (each row scaled as the caller likes), its basis size and
    penalty chosen by the approximate leave-one-out marginal log-likelihood of at most
    `CHOICE_UNITS` units (a subsample drawn with `seed`), then refitted on all units."""
    if units.along_u.shape[1] != u.size or units.along_v.shape[1] != v.size:
        raise InvalidParameterError(
            "units", (units.along_u.shape, units.along_v.shape), f"must be n x {u.size}, {v.size}"
        )
    if not penalties or min(penalties) <= 0.0:
        raise InvalidParameterError("penalties", penalties, "must be a non-empty list of > 0")
    if not sizes or min(sizes) < _DEGREE + 1 + order:
        raise InvalidParameterError("sizes", sizes, f"must be basis sizes of at least {4 + order}")
    choice = units.subsample(CHOICE_UNITS, seed)
    best: tuple[float, int, float, NDArray[np.float64]] | None = None
    for size in sizes:
        problem = _Problem.of(choice, u, v, size, order)
        c = problem.gaussian_start(u, v)
        for penalty in penalties:
            c, score = problem.fit(c, penalty)
            if best is None or score > best[0]:
                best = (score, size, penalty, c)
    assert best is not None
    score, size, penalty, c = best
    if choice is not units:
        c, _ = _Problem.of(units, u, v, size, order).fit(c, penalty)
    return LogSpline(
        u_knots=_knots(float(u[0]), float(u[-1]), size),
        v_knots=_knots(float(v[0]), float(v[-1]), size),
        coefficients=c,
        penalty=penalty,
        held_out=score,
    )
