"""Maximum-likelihood fit of the chain to transition counts (docs/model.md, section 6).

alpha and beta. Each transition i -> j out of rows 1..D is classified by direction: in tension
rows (i < c) j > i is the intended move (probability 1 - gamma), j = i a delay (beta) and
j < i an error (alpha); in relaxation rows (i > c) j < i is intended, j = i a delay and j > i
an error (a crash from D included); in row c, j = c has probability 1 - gamma and j != c has
gamma / 2. Jumps of more than one state are classified by direction too, and their share is
reported as a goodness-of-fit signal. With A errors, B delays, M moves out of c and N
intended moves the likelihood is

    L = alpha^A beta^B (gamma/2)^M (1 - gamma)^N,

which in (gamma, w = alpha / gamma) factors into gamma^(A+B+M) (1-gamma)^N w^A (1-w)^B, so

    gamma = (A+B+M) / (A+B+M+N),  alpha = gamma A / (A+B),  beta = gamma B / (A+B).

Standard errors come from the observed information; the 95% intervals are profile-likelihood
intervals (the set where the likelihood-ratio statistic is below the chi-square(1) 95% point),
which stay inside [0, 1] and keep their coverage near the boundary, where Wald intervals fail.
alpha and beta are not identifiable when A + B = 0.

p0(k). Each observation of state 0 that does not end the trip is y = 1 when the next state is 0;
logit p0 = a + b k in the traffic density k (veh/km), fitted by Newton's method on the grouped
binomial likelihood, with the covariance of (a, b) from the observed information (a quote
draws p0(k) from its normal approximation, docs/model.md, section 10); intercept only when no
density is known, when there is one density only, or when the data separate (the slope's MLE is
infinite then). p3 = terminal transitions / all transitions out of state 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special

from models.chain import RiskChain
from models.counts import StateZeroObservations, TransitionCounts
from models.errors import InvalidParameterError
from models.states import StateSpace

#: The chi-square(1) 95% point: the profile-likelihood interval's cut-off.
CHI2_95 = float(2.0 * special.gammaincinv(0.5, 0.95))  # chi2.ppf(0.95, df=1)
#: Deviances are capped so that root finding never sees an infinite endpoint.
_DEVIANCE_CAP = 1e12


@dataclass(frozen=True, slots=True)
class ParameterEstimate:
    """A fitted probability with its standard error and 95% interval.

    When `identifiable` is false the data say nothing about the parameter and every number is
    NaN.
    """

    value: float
    standard_error: float
    ci95_low: float
    ci95_high: float
    identifiable: bool

    @classmethod
    def unidentifiable(cls) -> ParameterEstimate:
        """The estimate of a parameter the data do not determine."""
        nan = math.nan
        return cls(value=nan, standard_error=nan, ci95_low=nan, ci95_high=nan, identifiable=False)


@dataclass(frozen=True, slots=True)
class DirectionCounts:
    """Transitions out of rows 1..D by their role in the likelihood."""

    errors: int
    """A: moves against the intended direction (probability alpha each)."""
    delays: int
    """B: stays in a tension or relaxation row (beta each)."""
    conflict_moves: int
    """M: moves out of the conflict state (gamma / 2 each)."""
    intended: int
    """N: intended moves, and stays in the conflict state (1 - gamma each)."""
    non_adjacent: int
    """Jumps of more than one state, included above by direction."""

    @property
    def total(self) -> int:
        """All transitions out of rows 1..D."""
        return self.errors + self.delays + self.conflict_moves + self.intended

    @property
    def non_adjacent_share(self) -> float:
        """Share of jumps of more than one state; NaN without transitions."""
        return self.non_adjacent / self.total if self.total else math.nan


@dataclass(frozen=True, slots=True)
class RowCounts:
    """Transitions out of each row 1..D by their role in the likelihood: the classification of
    `classify_rows` kept per row (index 0 is row 1). `DirectionCounts` is their sum; the `per_state`
    family (`models.families`) fits each row from its own."""

    conflict_state: int
    """c: the row whose moves are `conflict_moves` and whose stays are `intended`."""
    errors: NDArray[np.int64]
    """A_i: moves against the intended direction (0 in row c)."""
    delays: NDArray[np.int64]
    """B_i: stays in a tension or relaxation row (0 in row c)."""
    conflict_moves: NDArray[np.int64]
    """M: moves out of the conflict state (0 in every other row)."""
    intended: NDArray[np.int64]
    """N_i: intended moves, and stays in the conflict state."""
    non_adjacent: NDArray[np.int64]
    """Jumps of more than one state out of the row, included above by direction."""

    def __post_init__(self) -> None:
        for name in ("errors", "delays", "conflict_moves", "intended", "non_adjacent"):
            getattr(self, name).flags.writeable = False

    @property
    def n_rows(self) -> int:
        """D."""
        return int(self.errors.size)

    @property
    def deviations(self) -> NDArray[np.int64]:
        """k_i = A_i + B_i + M_i: the row's moves with probability gamma_i (or gamma_c / 2)."""
        total: NDArray[np.int64] = self.errors + self.delays + self.conflict_moves
        return total

    @property
    def totals(self) -> NDArray[np.int64]:
        """n_i: all transitions out of the row."""
        total: NDArray[np.int64] = self.deviations + self.intended
        return total

    def directions(self) -> DirectionCounts:
        """The counts of the paper family: each role summed over the rows."""
        return DirectionCounts(
            errors=int(self.errors.sum()),
            delays=int(self.delays.sum()),
            conflict_moves=int(self.conflict_moves.sum()),
            intended=int(self.intended.sum()),
            non_adjacent=int(self.non_adjacent.sum()),
        )


def classify_rows(matrix: NDArray[np.int64], conflict_state: int) -> RowCounts:
    """Sort the transitions out of each row 1..D of a (D+3) x (D+3) count matrix by
    direction (docs/model.md, section 6): the one place the classification is written."""
    counts = np.asarray(matrix, dtype=np.int64)
    D = counts.shape[0] - 3
    c = conflict_state
    rows = np.arange(1, D + 1)[:, None]
    cols = np.arange(D + 2)[None, :]
    block = counts[1 : D + 1, : D + 2]  # the terminal column is 0 in rows 1..D

    def by_row(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
        summed: NDArray[np.int64] = np.where(mask, block, 0).sum(axis=1)
        return summed

    below, same, above = by_row(cols < rows), by_row(cols == rows), by_row(cols > rows)
    state = rows[:, 0]
    tension, conflict, relaxation = state < c, state == c, state > c
    zero = np.zeros(D, dtype=np.int64)
    return RowCounts(
        conflict_state=c,
        errors=np.where(tension, below, np.where(relaxation, above, zero)),
        delays=np.where(conflict, zero, same),
        conflict_moves=np.where(conflict, below + above, zero),
        intended=np.where(tension, above, np.where(relaxation, below, same)),
        non_adjacent=by_row(np.abs(cols - rows) > 1),
    )


def classify_transitions(matrix: NDArray[np.int64], conflict_state: int) -> DirectionCounts:
    """Sort the transitions out of rows 1..D of a (D+3) x (D+3) count matrix by direction."""
    return classify_rows(matrix, conflict_state).directions()


def _log_likelihood(A: int, B: int, M: int, N: int, alpha: float, beta: float) -> float:
    """log L(alpha, beta) up to a constant; 0 log 0 = 0."""
    gamma = alpha + beta
    return float(
        special.xlogy(A, alpha)
        + special.xlogy(B, beta)
        + special.xlogy(M, gamma)
        + special.xlogy(N, max(0.0, 1.0 - gamma))
    )


def _profile_partner(fixed: float, k_partner: int, M: int, N: int) -> float:
    """argmax over x in [0, 1 - fixed] of k log x + M log(fixed + x) + N log(1 - fixed - x).

    The score equation is the quadratic (k+M+N) x^2 - b x - k fixed (1 - fixed) = 0 with
    b = k (1 - 2 fixed) + M (1 - fixed) - N fixed; its non-negative root is taken in the
    cancellation-free form.
    """
    room = 1.0 - fixed
    if room <= 0.0:
        return 0.0
    K = k_partner + M + N
    if K == 0:
        return 0.0
    b = k_partner * (1.0 - 2.0 * fixed) + M * room - N * fixed
    c = k_partner * fixed * room
    disc = math.sqrt(b * b + 4.0 * K * c)
    root = (b + disc) / (2.0 * K) if b >= 0.0 else (2.0 * c / (disc - b) if c > 0.0 else 0.0)
    return min(max(root, 0.0), room)


def _profile_interval(
    estimate: float, k_self: int, k_partner: int, M: int, N: int, best: float
) -> tuple[float, float]:
    """95% profile-likelihood interval of the parameter with count k_self."""

    def deviance(value: float) -> float:
        partner = _profile_partner(value, k_partner, M, N)
        log_l = _log_likelihood(k_self, k_partner, M, N, value, partner)
        return min(2.0 * (best - log_l), _DEVIANCE_CAP) - CHI2_95

    low = 0.0
    if estimate > 0.0 and deviance(0.0) > 0.0:
        low = float(optimize.brentq(deviance, 0.0, estimate, xtol=1e-15, rtol=1e-12))
    high = 1.0
    if estimate < 1.0 and deviance(1.0) > 0.0:
        high = float(optimize.brentq(deviance, estimate, 1.0, xtol=1e-15, rtol=1e-12))
    return low, high


@dataclass(frozen=True, slots=True)
class AlphaBetaFit:
    """The MLE of alpha and beta with the counts it came from."""

    directions: DirectionCounts
    alpha: ParameterEstimate
    beta: ParameterEstimate
    gamma: ParameterEstimate
    covariance: NDArray[np.float64]
    """2 x 2 covariance of (alpha, beta) from the observed information; NaN if unidentifiable."""


def gamma_share_mle(
    errors: ArrayLike, delays: ArrayLike, conflict_moves: ArrayLike, intended: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The closed-form MLE (gamma, w = alpha / gamma) for counts that broadcast together:

        gamma = (A+B+M) / (A+B+M+N),    w = A / (A+B),

    NaN where the data do not determine them (no data; A + B = 0 for w). `fit_alpha_beta`
    takes its point estimates from here, and so does the goodness-of-fit bootstrap, which
    refits many replicates at once."""
    A, B, M, N = np.broadcast_arrays(
        *(
            np.asarray(value, dtype=np.float64)
            for value in (errors, delays, conflict_moves, intended)
        )
    )
    n, errors_delays = A + B + M + N, A + B
    with np.errstate(invalid="ignore", divide="ignore"):
        gamma = np.where(n > 0, (errors_delays + M) / n, math.nan)
        w = np.where(errors_delays > 0, A / errors_delays, math.nan)
    return gamma, w


def fit_alpha_beta(directions: DirectionCounts) -> AlphaBetaFit:
    """Closed-form MLE of alpha and beta, standard errors and profile 95% intervals."""
    A, B, M, N = (
        directions.errors,
        directions.delays,
        directions.conflict_moves,
        directions.intended,
    )
    n = A + B + M + N
    nan_cov = np.full((2, 2), math.nan)
    if n == 0:
        none = ParameterEstimate.unidentifiable()
        return AlphaBetaFit(directions, none, none, none, nan_cov)
    gamma_mle, w_mle = gamma_share_mle(A, B, M, N)
    gamma = float(gamma_mle)
    var_gamma = gamma * (1.0 - gamma) / n
    gamma_low, gamma_high = _binomial_profile_interval(A + B + M, N)
    gamma_est = ParameterEstimate(gamma, math.sqrt(var_gamma), gamma_low, gamma_high, True)
    if A + B == 0:
        none = ParameterEstimate.unidentifiable()
        return AlphaBetaFit(directions, none, none, gamma_est, nan_cov)
    w = float(w_mle)
    alpha, beta = gamma * w, gamma * (1.0 - w)
    # Observed information is block-diagonal in (gamma, w); the delta method maps it back.
    var_w = w * (1.0 - w) / (A + B)
    jacobian = np.array([[w, gamma], [1.0 - w, -gamma]])
    covariance = jacobian @ np.diag([var_gamma, var_w]) @ jacobian.T
    best = _log_likelihood(A, B, M, N, alpha, beta)
    a_low, a_high = _profile_interval(alpha, A, B, M, N, best)
    b_low, b_high = _profile_interval(beta, B, A, M, N, best)
    return AlphaBetaFit(
        directions=directions,
        alpha=ParameterEstimate(alpha, math.sqrt(covariance[0, 0]), a_low, a_high, True),
        beta=ParameterEstimate(beta, math.sqrt(covariance[1, 1]), b_low, b_high, True),
        gamma=gamma_est,
        covariance=covariance,
    )


def _binomial_profile_interval(successes: int, failures: int) -> tuple[float, float]:
    """95% likelihood-ratio interval of a binomial probability."""
    n = successes + failures
    p = successes / n
    best = float(special.xlogy(successes, p) + special.xlogy(failures, 1.0 - p))

    def deviance(q: float) -> float:
        log_l = float(special.xlogy(successes, q) + special.xlogy(failures, 1.0 - q))
        return min(2.0 * (best - log_l), _DEVIANCE_CAP) - CHI2_95

    low = 0.0 if successes == 0 else float(optimize.brentq(deviance, 0.0, p, xtol=1e-15))
    high = 1.0 if failures == 0 else float(optimize.brentq(deviance, p, 1.0, xtol=1e-15))
    return low, high


@dataclass(frozen=True, slots=True)
class P0Model:
    """logit p0(k) = intercept + slope_per_veh_per_km * k, fitted to state-0 observations.

    `intercept` is +-inf when every observation stayed (or every one moved); then p0 is 1 (or
    0) at every density. `slope_identifiable` is false for an intercept-only fit.
    """

    intercept: float
    slope_per_veh_per_km: float
    intercept_se: float
    slope_se: float
    slope_identifiable: bool
    n_observations: int
    reference_density_veh_per_km: float = math.nan
    """The observation-weighted mean density of the data; p0() uses it when given no density.
    NaN for an intercept-only fit, where density plays no part."""
    intercept_slope_cov: float = math.nan
    """Cov(intercept, slope) of the MLE (the inverse observed information, as the standard
    errors): with them, the normal approximation of (intercept, slope) that a quote draws
    p0(k) from (docs/model.md, section 10). NaN for an intercept-only fit."""

    def p0(self, density_veh_per_km: float | None = None) -> float:
        """p0 at a density (veh/km); without one, at the data's reference density.

        An intercept-only model ignores the density.
        """
        eta = self.intercept
        if density_veh_per_km is not None:
            if not (math.isfinite(density_veh_per_km) and density_veh_per_km >= 0.0):
                raise InvalidParameterError(
                    "density_veh_per_km", density_veh_per_km, "must be a finite number >= 0"
                )
        elif self.slope_identifiable:
            density_veh_per_km = self.reference_density_veh_per_km
        if self.slope_identifiable and density_veh_per_km is not None:
            eta = eta + self.slope_per_veh_per_km * density_veh_per_km
        return float(special.expit(eta))


def fit_p0(observations: StateZeroObservations) -> P0Model:
    """MLE of the logistic p0(k) model; raises when there are no observations."""
    stays, moves = observations.total_stays, observations.total_moves
    n = stays + moves
    if n == 0:
        raise InvalidParameterError("p0", "no data", "no transition out of state 0 to fit p0 on")
    all_known = observations.unknown_stays == 0 and observations.unknown_moves == 0
    k = observations.densities_veh_per_km
    y1, y0 = observations.stays.astype(np.float64), observations.moves.astype(np.float64)
    if all_known and _slope_estimable(k, y1, y0):
        fitted = _logistic_newton(k, y1, y0)
        if fitted is not None:
            intercept, slope, cov = fitted
            return P0Model(
                intercept=intercept,
                slope_per_veh_per_km=slope,
                intercept_se=math.sqrt(cov[0, 0]),
                slope_se=math.sqrt(cov[1, 1]),
                slope_identifiable=True,
                n_observations=n,
                reference_density_veh_per_km=float(np.average(k, weights=y1 + y0)),
                intercept_slope_cov=float(cov[0, 1]),
            )
    intercept = float(special.logit(stays / n))
    se = math.sqrt(1.0 / stays + 1.0 / moves) if stays and moves else math.inf
    return P0Model(
        intercept=intercept,
        slope_per_veh_per_km=0.0,
        intercept_se=se,
        slope_se=math.nan,
        slope_identifiable=False,
        n_observations=n,
    )


def _slope_estimable(
    k: NDArray[np.float64], y1: NDArray[np.float64], y0: NDArray[np.float64]
) -> bool:
    """Whether the logistic MLE with a slope exists: both outcomes overlap in density.

    Without overlap the data are (quasi-)separated and the slope's MLE is infinite.
    """
    if np.unique(k).size < 2 or not (y1.sum() > 0 and y0.sum() > 0):
        return False
    k1, k0 = k[y1 > 0], k[y0 > 0]
    return bool(k1.min() < k0.max() and k0.min() < k1.max())


def _logistic_newton(
    k: NDArray[np.float64], y1: NDArray[np.float64], y0: NDArray[np.float64]
) -> tuple[float, float, NDArray[np.float64]] | None:
    """Newton's method with step halving for logit p = a + b k on grouped binomial data.

    Works on the centred and scaled density for conditioning; returns (a, b, covariance) on
    the original scale, or None if it did not converge.
    """
    trials = y1 + y0
    centre = float(np.average(k, weights=trials))
    scale = float(np.sqrt(np.average((k - centre) ** 2, weights=trials)))
    x = (k - centre) / scale
    design = np.column_stack((np.ones_like(x), x))
    theta = np.array([float(special.logit(y1.sum() / trials.sum())), 0.0])

    def log_likelihood(params: NDArray[np.float64]) -> float:
        eta = design @ params
        return float(np.sum(y1 * special.log_expit(eta) + y0 * special.log_expit(-eta)))

    current = log_likelihood(theta)
    for _ in range(100):
        p = special.expit(design @ theta)
        gradient = design.T @ (y1 - trials * p)
        information = design.T @ (design * (trials * p * (1.0 - p))[:, None])
        step = np.linalg.solve(information, gradient)
        candidate, shrink = theta + step, 1.0
        proposed = log_likelihood(candidate)
        while proposed < current and shrink > 1e-10:
            shrink *= 0.5
            candidate = theta + shrink * step
            proposed = log_likelihood(candidate)
        theta, previous, current = candidate, current, proposed
        if np.max(np.abs(shrink * step)) < 1e-12 or abs(current - previous) < 1e-14 * abs(current):
            break
    else:
        return None
    p = special.expit(design @ theta)
    information = design.T @ (design * (trials * p * (1.0 - p))[:, None])
    cov_scaled = np.linalg.inv(information)
    # a + b k = theta0 + theta1 (k - centre) / scale.
    to_original = np.array([[1.0, -centre / scale], [0.0, 1.0 / scale]])
    cov = to_original @ cov_scaled @ to_original.T
    intercept = float(theta[0] - theta[1] * centre / scale)
    slope = float(theta[1] / scale)
    return intercept, slope, cov


def fit_p3(counts: TransitionCounts) -> ParameterEstimate:
    """p3 = terminal transitions / all transitions out of state 0, with a 95% LR interval."""
    row = counts.matrix[0]
    ends, total = int(row[counts.space.terminal_state]), int(row.sum())
    if total == 0:
        return ParameterEstimate.unidentifiable()
    p3 = ends / total
    low, high = _binomial_profile_interval(ends, total - ends)
    return ParameterEstimate(p3, math.sqrt(p3 * (1.0 - p3) / total), low, high, True)


@dataclass(frozen=True, slots=True)
class RiskFit:
    """Everything a risk profile needs: the fitted chain parameters and the data behind them."""

    space: StateSpace
    counts: TransitionCounts
    alpha_beta: AlphaBetaFit
    p0_model: P0Model | None
    """None when no transition out of state 0 was observed."""
    p3: ParameterEstimate

    @property
    def alpha(self) -> ParameterEstimate:
        """The error probability."""
        return self.alpha_beta.alpha

    @property
    def beta(self) -> ParameterEstimate:
        """The delay probability."""
        return self.alpha_beta.beta

    @property
    def non_adjacent_share(self) -> float:
        """Share of transitions out of rows 1..D that jump more than one state."""
        return self.alpha_beta.directions.non_adjacent_share

    @property
    def identifiable(self) -> bool:
        """Whether alpha, beta, p0 and p3 are all determined, so the chain can be solved."""
        return self.alpha.identifiable and self.p0_model is not None and self.p3.identifiable

    def unidentifiable_parameters(self) -> list[str]:
        """Names of the parameters the data do not determine."""
        missing = [
            name
            for name, est in (("alpha", self.alpha), ("beta", self.beta))
            if not est.identifiable
        ]
        if self.p0_model is None:
            missing.append("p0")
        if not self.p3.identifiable:
            missing.append("p3")
        return missing

    def chain(
        self,
        *,
        density_veh_per_km: float | None = None,
        alpha: float | None = None,
        beta: float | None = None,
        space: StateSpace | None = None,
    ) -> RiskChain:
        """The fitted chain at a traffic density, optionally with overridden alpha, beta or c.

        Overrides answer "what if" questions: a lower alpha (a better autopilot kit) or another
        conflict state on the same intervals.
        """
        alpha_value = self.alpha.value if alpha is None else alpha
        beta_value = self.beta.value if beta is None else beta
        missing = [
            name
            for name, value in (("alpha", alpha_value), ("beta", beta_value))
            if math.isnan(value)
        ]
        if self.p0_model is None:
            missing.append("p0")
        if not self.p3.identifiable:
            missing.append("p3")
        if missing or self.p0_model is None:
            raise InvalidParameterError(
                missing[0], "not identifiable", "the data do not determine " + ", ".join(missing)
            )
        return RiskChain.from_parameters(
            space or self.space,
            alpha=alpha_value,
            beta=beta_value,
            p0=self.p0_model.p0(density_veh_per_km),
            p3=self.p3.value,
        )


def fit_risk_model(counts: TransitionCounts) -> RiskFit:
    """Fit alpha, beta, p0(k) and p3 to a vehicle's transition counts."""
    directions = classify_transitions(counts.matrix, counts.space.conflict_state)
    state0 = counts.state0
    p0_model = fit_p0(state0) if state0.total_stays + state0.total_moves > 0 else None
    return RiskFit(
        space=counts.space,
        counts=counts,
        alpha_beta=fit_alpha_beta(directions),
        p0_model=p0_model,
        p3=fit_p3(counts),
    )
