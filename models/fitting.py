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

import functools
import math
from collections.abc import Callable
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
#: The two-sided 95% point of the standard normal: a Wald interval's multiplier.
Z95 = float(special.ndtri(0.975))  # norm.ppf(0.975)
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


@functools.lru_cache(maxsize=64)
def _role_weights(n_states: int, conflict_state: int) -> NDArray[np.int64]:
    """W[i - 1, j, r] = 1 where a transition i -> j out of row i in 1..D has role r: error,
    delay, conflict move, intended move, then (besides its role) a jump of more than one
    state (docs/model.md, section 6): the one place the classification is written. The
    terminal column is left out (0 in rows 1..D)."""
    D, c = n_states - 3, conflict_state
    rows = np.arange(1, D + 1)[:, None]
    cols = np.arange(D + 2)[None, :]
    below, same, above = cols < rows, cols == rows, cols > rows
    tension, conflict, relaxation = rows < c, rows == c, rows > c
    weights = np.stack(
        [
            (tension & below) | (relaxation & above),
            ~conflict & same,
            conflict & ~same,
            (tension & above) | (relaxation & below) | (conflict & same),
            np.abs(cols - rows) > 1,
        ],
        axis=-1,
    ).astype(np.int64)
    weights.flags.writeable = False
    return weights


def _row_roles(
    counts: NDArray[np.int64], conflict_state: int
) -> tuple[
    NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], NDArray[np.int64]
]:
    """Errors, delays, conflict moves, intended moves and non-adjacent jumps out of each row
    1..D of (D+3) x (D+3) count matrices stacked on any leading axes, each of shape (..., D)."""
    n = counts.shape[-1]
    block = counts[..., 1 : n - 2, : n - 1]
    roles = np.einsum("...ij,ijr->r...i", block, _role_weights(n, conflict_state))
    errors, delays, conflict_moves, intended, non_adjacent = roles
    return errors, delays, conflict_moves, intended, non_adjacent


def classify_rows(matrix: NDArray[np.int64], conflict_state: int) -> RowCounts:
    """Sort the transitions out of each row 1..D of a (D+3) x (D+3) count matrix by
    direction (docs/model.md, section 6)."""
    errors, delays, conflict_moves, intended, non_adjacent = _row_roles(
        np.asarray(matrix, dtype=np.int64), conflict_state
    )
    return RowCounts(
        conflict_state=conflict_state,
        errors=errors,
        delays=delays,
        conflict_moves=conflict_moves,
        intended=intended,
        non_adjacent=non_adjacent,
    )


def classify_trips(matrices: NDArray[np.int64], conflict_state: int) -> NDArray[np.int64]:
    """`classify_transitions` of each of m trips at once: from their (D+3) x (D+3) counts
    stacked as m x (D+3) x (D+3), an m x 4 array of A, B, M, N (`DirectionCounts`' errors,
    delays, conflict moves and intended moves)."""
    errors, delays, conflict_moves, intended, _ = _row_roles(
        np.asarray(matrices, dtype=np.int64), conflict_state
    )
    totals: NDArray[np.int64] = np.stack([errors, delays, conflict_moves, intended], axis=-1).sum(
        axis=-2
    )
    return totals


def classify_transitions(matrix: NDArray[np.int64], conflict_state: int) -> DirectionCounts:
    """Sort the transitions out of rows 1..D of a (D+3) x (D+3) count matrix by direction."""
    return classify_rows(matrix, conflict_state).directions()


def _excess(u: float) -> float:
    """u - log(1 + u) >= 0 for u > -1 (+inf at u <= -1), to full relative precision.

    For |u| < 1e-3 its series u^2/2 - u^3/3 + ... - u^7/7 (the first term left off is below
    1e-18 of the sum); beyond, the subtraction loses at most a few digits of 16.
    """
    if u <= -1.0:
        return math.inf
    if abs(u) < 1e-3:
        return u * u * (0.5 + u * (-1 / 3 + u * (0.25 + u * (-0.2 + u * (1 / 6 + u * (-1 / 7))))))
    return u - math.log1p(u)


def _deviance_term(observed: int, relative_change: float, expected: float) -> float:
    """One cell's share of a likelihood-ratio statistic in the form 2 sum(o log(o/e) - o + e).

    With o > 0 it is o (u - log(1 + u)), u = e/o - 1 = `relative_change` (of the cell's
    probability from its MLE), a sum of terms >= 0 that never subtracts two large
    log-likelihoods; with o = 0 it is e. The cells' expected counts sum to their observed ones
    at every parameter value, which is what makes 2 log(L_max / L) equal to this sum.
    """
    return observed * _excess(relative_change) if observed > 0 else expected


def _capped(statistic: float) -> float:
    return min(statistic, _DEVIANCE_CAP) - CHI2_95


def _profile_partner(fixed: float, k_partner: int, M: int, N: int) -> tuple[float, float]:
    """argmax over x in [0, 1 - fixed] of k log x + M log(fixed + x) + N log(1 - fixed - x),
    with 1 - fixed - x there: (partner, rest).

    The score equation is the quadratic (k+M+N) x^2 - b x - k fixed (1 - fixed) = 0 with
    b = k (1 - 2 fixed) + M (1 - fixed) - N fixed; its non-negative root is taken in the
    cancellation-free form. The rest z = 1 - fixed - x solves (k+M+N) z^2 - b' z + N r = 0
    (r = 1 - fixed, b' = N (1 + r) + k + M r), its smaller root, taken in the same form: each
    keeps its digits however small, where room - x would lose those of a z near 1e-16.
    """
    room = 1.0 - fixed
    if room <= 0.0:
        return 0.0, 0.0
    K = k_partner + M + N
    if K == 0:
        return 0.0, room
    b = k_partner * (1.0 - 2.0 * fixed) + M * room - N * fixed
    c = k_partner * fixed * room
    disc = math.sqrt(b * b + 4.0 * K * c)
    root = (b + disc) / (2.0 * K) if b >= 0.0 else (2.0 * c / (disc - b) if c > 0.0 else 0.0)
    b_rest = N * (1.0 + room) + k_partner + M * room
    rest_disc = math.sqrt(max(0.0, b_rest * b_rest - 4.0 * K * N * room))
    rest = 2.0 * N * room / (b_rest + rest_disc) if N > 0 else 0.0
    return min(max(root, 0.0), room), min(max(rest, 0.0), room)


def _alpha_beta_deviance(
    counts: tuple[int, int, int, int],
    mle: tuple[float, float, float],
    alpha: float,
    beta: float,
    rest: float,
) -> float:
    """2 log(L(alpha_hat, beta_hat) / L(alpha, beta)) for the counts (A, B, M, N), where
    `rest` = 1 - alpha - beta (given, so that it keeps its digits when it is tiny).

    With K = (A+B) / gamma_hat the cells' expected counts are K alpha, K beta, M gamma /
    gamma_hat and n (1 - gamma) (n = A+B+M+N); they sum to n at every (alpha, beta), and equal
    the counts at the MLE, so the statistic is a sum of `_deviance_term`s: exact to a few
    digits of 16 even when the counts are near 2^53 (a difference of two log-likelihoods of
    1e16 would have lost every digit).
    """
    A, B, M, N = counts
    alpha_hat, beta_hat, gamma_hat = mle
    n = A + B + M + N
    K = (A + B) / gamma_hat
    rest_hat = N / n  # 1 - gamma_hat, without the rounding of 1 - a float
    # gamma - gamma_hat from whichever side holds its digits.
    gamma_change = rest_hat - rest if rest_hat < 0.5 else (alpha - alpha_hat) + (beta - beta_hat)
    return 2.0 * (
        _deviance_term(A, (alpha - alpha_hat) / alpha_hat if A else 0.0, K * alpha)
        + _deviance_term(B, (beta - beta_hat) / beta_hat if B else 0.0, K * beta)
        + _deviance_term(M, gamma_change / gamma_hat if M else 0.0, 0.0)
        + _deviance_term(N, (rest - rest_hat) / rest_hat if N else 0.0, n * rest)
    )


def _profile_interval(
    counts: tuple[int, int, int, int], mle: tuple[float, float, float], *, of_alpha: bool
) -> tuple[float, float]:
    """95% profile-likelihood interval of alpha (or of beta, `of_alpha` false)."""
    A, B, M, N = counts
    k_partner = B if of_alpha else A
    estimate = mle[0] if of_alpha else mle[1]

    def deviance(value: float) -> float:
        partner, rest = _profile_partner(value, k_partner, M, N)
        alpha, beta = (value, partner) if of_alpha else (partner, value)
        return _capped(_alpha_beta_deviance(counts, mle, alpha, beta, rest))

    return _interval_around(deviance, estimate, xtol=1e-15, rtol=4 * np.finfo(float).eps)


def _interval_around(
    deviance: Callable[[float], float], estimate: float, *, xtol: float, rtol: float
) -> tuple[float, float]:
    """Where `deviance` (the statistic minus its cut-off) crosses 0 either side of the MLE.

    An end stays at 0 (or 1) when the statistic is below the cut-off there. Where floats
    cannot resolve the MLE from its neighbours (a share within about 1e-16 of 0 or 1 with
    counts near 2^53: the statistic at the estimate itself is then not below the cut-off),
    that end is the estimate: the interval is narrower there than the float spacing.
    """
    resolved = deviance(estimate) < 0.0
    low = 0.0
    if estimate > 0.0 and deviance(0.0) > 0.0:
        low = (
            float(optimize.brentq(deviance, 0.0, estimate, xtol=xtol, rtol=rtol))
            if resolved
            else estimate
        )
    high = 1.0
    if estimate < 1.0 and deviance(1.0) > 0.0:
        high = (
            float(optimize.brentq(deviance, estimate, 1.0, xtol=xtol, rtol=rtol))
            if resolved
            else estimate
        )
    return min(low, estimate), max(high, estimate)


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
    gamma_low, gamma_high = min(gamma_low, gamma), max(gamma_high, gamma)  # one rounding apart
    gamma_est = ParameterEstimate(gamma, math.sqrt(var_gamma), gamma_low, gamma_high, True)
    if A + B == 0:
        none = ParameterEstimate.unidentifiable()
        return AlphaBetaFit(directions, none, none, gamma_est, nan_cov)
    w = float(w_mle)
    other = B / (A + B)  # 1 - w, without the rounding of 1 - a float
    alpha, beta = gamma * w, gamma * other
    # Observed information is block-diagonal in (gamma, w); the delta method maps it back.
    var_w = w * other / (A + B)
    jacobian = np.array([[w, gamma], [other, -gamma]])
    covariance = jacobian @ np.diag([var_gamma, var_w]) @ jacobian.T
    mle = (alpha, beta, gamma)
    a_low, a_high = _profile_interval((A, B, M, N), mle, of_alpha=True)
    b_low, b_high = _profile_interval((A, B, M, N), mle, of_alpha=False)
    return AlphaBetaFit(
        directions=directions,
        alpha=ParameterEstimate(alpha, math.sqrt(covariance[0, 0]), a_low, a_high, True),
        beta=ParameterEstimate(beta, math.sqrt(covariance[1, 1]), b_low, b_high, True),
        gamma=gamma_est,
        covariance=covariance,
    )


def _binomial_profile_interval(successes: int, failures: int) -> tuple[float, float]:
    """95% likelihood-ratio interval of a binomial probability.

    The statistic is 2 [s (u - log(1 + u)) + f (v - log(1 + v))] with u = (n q - s) / s and
    v = (s - n q) / f (`_deviance_term`), which keeps its digits for counts near 2^53. It is
    solved on the side of the smaller share (q <= 1/2, where floats resolve it finely) and
    mirrored: a share within 1e-16 of 1 is then found as 1 minus a small number.
    """
    n = successes + failures
    p = successes / n
    if successes > failures:
        low, high = _binomial_profile_interval(failures, successes)
        return min(1.0 - high, p), max(1.0 - low, p)

    def deviance(q: float) -> float:
        gap = n * q - successes
        return _capped(
            2.0
            * (
                _deviance_term(successes, gap / successes if successes else 0.0, n * q)
                + _deviance_term(failures, -gap / failures if failures else 0.0, n * (1 - q))
            )
        )

    return _interval_around(deviance, p, xtol=1e-300, rtol=4 * np.finfo(float).eps)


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
