"""Model families of rows 1..D (docs/model.md, section 14): `paper` and `per_state`.

Family `paper` (eq. 10-11) has one alpha, beta for all rows 1..D. Family `per_state` gives each
row its own, by the fit's classification of the row's transitions (`models.fitting.classify_rows`;
jumps of more than one state count by direction):

    tension row i < c      to i+1 1 - gamma_i (intended), stay beta_i, to i-1 alpha_i (error)
    row c                  stay 1 - gamma_c, to c-1 and to c+1 gamma_c / 2 each
    relaxation row i > c   to i-1 1 - gamma_i (intended), stay beta_i, to i+1 alpha_i (error;
                           from D the crash)

with gamma_i = alpha_i + beta_i: row c gives gamma_c only, so 2D - 1 parameters. Both families
keep the chain tridiagonal on 0..D, so `models.exit.birth_death_exit_analysis` solves either
exactly (`per_state_exit`), and the paper chain is the per_state chain with all rows equal.

Likelihood. In (gamma_i, theta_i = alpha_i / gamma_i), as `models.credibility` works, row i's
likelihood factorises into two binomial kernels,

    row i != c:  gamma_i^(A_i+B_i) (1 - gamma_i)^(N_i)  x  theta_i^(A_i) (1 - theta_i)^(B_i),
    row c:       gamma_c^(M) (1 - gamma_c)^(N_c)  x  2^-M,

so the per-row MLE is closed-form: gamma_i = (A_i+B_i) / n_i (row c: M / n_c), theta_i =
A_i / (A_i + B_i). A row without data does not identify gamma_i; one with A_i + B_i = 0 does
not identify theta_i; theta_c is never a parameter (`PerStateEstimate` carries the shared theta
there, so that alpha_c, beta_c split gamma_c as the paper chain does; only their sum enters the
chain).

Shrinkage (`shrink_per_state`). Each row is pulled toward the vehicle's shared estimate
(g, t), the centre the caller gives (the paper fit's MLE, or its posterior means under a fleet
prior), by conjugate Beta priors

    gamma_i ~ Beta(s_g g, s_g (1 - g)),     theta_i ~ Beta(s_t t, s_t (1 - t)),

row c's gamma_c under the same gamma prior. The per_state point estimates are the posterior
means, Buhlmann's credibility-weighted means

    gamma_i = (s_g g + k_i) / (s_g + n_i) = Z_i k_i / n_i + (1 - Z_i) g,   Z_i = n_i / (n_i + s_g),

(theta likewise with A_i of A_i + B_i and s_t), so a row without data gets the centre. At a
centre of exactly 0 or 1 the Beta is degenerate; the same weighted mean is used (it is the
limit of the posterior mean as the centre moves to the end). Without strengths (no fleet fit
available) a row gets its MLE where it identifies it and the centre where it does not.

The strengths (`fit_per_state_strength`) are fitted across a tenant's fleet by empirical Bayes
(as the fleet prior is, docs/model.md, section 10, on the same likelihood,
`models.credibility.beta_binomial_log_likelihood`; but where the fleet prior fits one mean for
all units together with s, here each unit's mean is held fixed): for each part, one
concentration s maximises the beta-binomial marginal likelihood

    log L(s) = sum_units  ln B(k_u + s m_u, n_u - k_u + s (1 - m_u)) - ln B(s m_u, s (1 - m_u))

(binomial coefficients, a constant, left out) over the (vehicle, row) units with data, each
unit's mean m_u fixed at its vehicle's shared estimate (the pooled MLE over the vehicle's
rows). It is a 1-D bounded maximisation over log s in [log 1e-6, log 1e6]; a fit at the upper
bound means the rows do not differ beyond the binomial noise, and says so (`capped`), as
`models.credibility` caps a + b at 10^6. Units whose mean is 0 or 1 (the vehicle never, or
always, deviated) have a degenerate Beta and a likelihood free of s: they are skipped and
counted. A vehicle with a single unit in a part is skipped too: its mean is that unit's own
proportion, so it says nothing of how rows differ and would pull s toward the cap. Fixing each
mean at the same data's pooled MLE still biases s upward a little (as the ML variance divides
by n, not n - 1): with R rows per vehicle, by about R / (R - 1) when the rows differ much more
than the binomial noise (docs/model.md, section 14).

Comparison (`compare_families`). Each family's log-likelihood at its MLE over rows 1..D, the
2^-M constant included in both (each is then the log-probability of the classified moves);
n_parameters counts the parameters the data identify; BIC = -2 log L + k ln n with n the
transitions in rows 1..D; the likelihood-ratio statistic 2 (log L_per_state - log L_paper) with
df = k_per_state - k_paper, referred to chi-square. The families are nested (paper is per_state
with equal rows), so the chi-square is the large-sample law under the paper family; with a row
MLE on the boundary (gamma_i or theta_i at 0 or 1: a row with no errors, say) it is an
approximation, as it is with little data per row. BIC's choice is consistent: with enough data
it picks the true family.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import optimize, special

from models.chain import ROW_SUM_TOLERANCE, chain_bands, require_probability, row_log_ratios
from models.counts import TransitionCounts
from models.credibility import (
    MAX_CONCENTRATION,
    MIN_CONCENTRATION,
    MIN_UNITS,
    beta_binomial_log_likelihood,
)
from models.errors import ConfigMismatchError, InvalidParameterError
from models.exit import ExitAnalysis, birth_death_exit_analysis
from models.fitting import RowCounts, classify_rows
from models.states import StateSpace

#: The model families a tenant may choose.
Family = Literal["paper", "per_state"]
_LOG_2 = math.log(2.0)


def row_counts(counts: TransitionCounts) -> RowCounts:
    """Each row's A_i, B_i, M, N_i of a vehicle's counts (`classify_rows`'s classification)."""
    return classify_rows(counts.matrix, counts.space.conflict_state)


def _ratio(successes: NDArray[np.int64], trials: NDArray[np.int64]) -> NDArray[np.float64]:
    """successes / trials, NaN where trials = 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio: NDArray[np.float64] = np.where(trials > 0, successes / trials, math.nan)
    return ratio


def _read_only(array: NDArray[np.float64] | NDArray[np.bool_]) -> None:
    array.flags.writeable = False


@dataclass(frozen=True, slots=True)
class PerStateEstimate:
    """Point estimates of the per_state family, one entry per row 1..D (index 0 is row 1).

    gamma_i = alpha_i + beta_i and theta_i = alpha_i / gamma_i; NaN where the estimate is an
    MLE the data do not identify (`fit_per_state`), never for a shrunk one.
    """

    rows: RowCounts
    """The per-row counts the estimate came from."""
    gamma: NDArray[np.float64]
    """gamma_i: the probability of a deviation (row c: of leaving c)."""
    theta: NDArray[np.float64]
    """theta_i: the share of deviations that are errors; at row c (not a per_state parameter)
    the shared theta, so that alpha_c, beta_c split gamma_c as the paper chain's do."""
    gamma_identified: NDArray[np.bool_]
    """Whether row i's data identify gamma_i (n_i > 0)."""
    theta_identified: NDArray[np.bool_]
    """Whether row i's data identify theta_i (A_i + B_i > 0; always false at row c)."""

    def __post_init__(self) -> None:
        for band in (self.gamma, self.theta, self.gamma_identified, self.theta_identified):
            _read_only(band)

    @property
    def alpha(self) -> NDArray[np.float64]:
        """alpha_i = gamma_i theta_i, the error probability of row i."""
        alpha: NDArray[np.float64] = self.gamma * self.theta
        return alpha

    @property
    def beta(self) -> NDArray[np.float64]:
        """beta_i = gamma_i (1 - theta_i), the delay probability of row i."""
        beta: NDArray[np.float64] = self.gamma * (1.0 - self.theta)
        return beta

    @property
    def n_parameters(self) -> int:
        """The per_state parameters the data identify (at most 2D - 1)."""
        return int(self.gamma_identified.sum() + self.theta_identified.sum())


def _estimate(
    rows: RowCounts, gamma: NDArray[np.float64], theta: NDArray[np.float64]
) -> PerStateEstimate:
    conflict = np.arange(1, rows.n_rows + 1) == rows.conflict_state
    return PerStateEstimate(
        rows=rows,
        gamma=gamma,
        theta=theta,
        gamma_identified=rows.totals > 0,
        theta_identified=(rows.errors + rows.delays > 0) & ~conflict,
    )


def fit_per_state(counts: TransitionCounts) -> PerStateEstimate:
    """The per-row MLE: gamma_i = k_i / n_i, theta_i = A_i / (A_i + B_i); NaN where a row
    does not identify them. Row c's theta is the vehicle's shared A / (A + B) (NaN when
    A + B = 0)."""
    rows = row_counts(counts)
    gamma = _ratio(rows.deviations, rows.totals)
    theta = _ratio(rows.errors, rows.errors + rows.delays)
    shared = _ratio(rows.errors.sum(keepdims=True), (rows.errors + rows.delays).sum(keepdims=True))
    theta[rows.conflict_state - 1] = shared[0]
    return _estimate(rows, gamma, theta)


@dataclass(frozen=True, slots=True)
class StrengthFit:
    """One part's empirical-Bayes concentration (the Beta prior's a + b) and its fit."""

    concentration: float
    """s: how many observations of the row the shared estimate is worth."""
    log_likelihood: float
    """The beta-binomial marginal log-likelihood at s (binomial coefficients left out)."""
    n_units: int
    """(vehicle, row) units the fit used."""
    n_skipped: int
    """Units with data left out: a vehicle mean of 0 or 1, or a vehicle's only unit."""
    capped: bool
    """True when s ran to the cap (10^6): the rows do not differ beyond the binomial noise."""


@dataclass(frozen=True, slots=True)
class PerStateStrength:
    """How strongly each row is shrunk toward the vehicle's shared estimate."""

    gamma: StrengthFit
    """s_g of gamma_i ~ Beta(s_g g, s_g (1 - g)) (every row, c included)."""
    theta: StrengthFit
    """s_t of theta_i ~ Beta(s_t t, s_t (1 - t)) (rows other than c)."""


@dataclass(frozen=True, slots=True)
class RowShrinkage:
    """A vehicle's per_state rows as a function of its shared (gamma, theta): the map of
    `shrink_per_state`, for many shared points at once, so that a posterior over the shared
    parameters carries the rows with it (`models.posterior.PricingPosterior`'s `rows`).

    With strengths, row i at the shared (g, t) is the conjugate update

        gamma_i = (s_g g + k_i) / (s_g + n_i),   theta_i = (s_t t + A_i) / (s_t + A_i + B_i);

    without, the row's MLE where its data identify it and (g, t) where they do not. Row c's
    theta is t (only gamma_c enters the chain)."""

    rows: RowCounts
    strength: PerStateStrength | None

    @classmethod
    def of(cls, counts: TransitionCounts, strength: PerStateStrength | None) -> RowShrinkage:
        """The map of a vehicle's counts."""
        return cls(row_counts(counts), strength)

    def rows_at(
        self, gamma: ArrayLike, theta: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(gamma_i, theta_i) of rows 1..D at shared points that broadcast together (shape
        S): arrays of shape S + (D,), rows last."""
        g = np.asarray(gamma, dtype=np.float64)[..., None]
        t = np.asarray(theta, dtype=np.float64)[..., None]
        rows = self.rows
        k, n = rows.deviations, rows.totals
        errors, deviations = rows.errors, rows.errors + rows.delays
        if self.strength is None:
            row_gamma = np.where(n > 0, _ratio(k, n), g)
            row_theta = np.where(deviations > 0, _ratio(errors, deviations), t)
        else:
            s_g, s_t = self.strength.gamma.concentration, self.strength.theta.concentration
            row_gamma = (s_g * g + k) / (s_g + n)
            row_theta = (s_t * t + errors) / (s_t + deviations)
        row_gamma, row_theta = np.broadcast_arrays(row_gamma, row_theta)
        row_theta = row_theta.copy()
        row_theta[..., rows.conflict_state - 1] = t[..., 0]
        return row_gamma.astype(np.float64), row_theta.astype(np.float64)


def shrink_per_state(
    counts: TransitionCounts,
    *,
    centre_gamma: float,
    centre_theta: float,
    strength: PerStateStrength | None,
) -> PerStateEstimate:
    """Posterior means of each row's gamma_i, theta_i under Beta priors centred on the
    vehicle's shared (g, t) with the strengths' concentrations (the conjugate update of
    `RowShrinkage`): a row without data gets the centre; row c's theta is the centre t.
    Without strengths, the MLE where the row identifies it and the centre where it does
    not."""
    g = require_probability("centre_gamma", centre_gamma)
    t = require_probability("centre_theta", centre_theta)
    shrinkage = RowShrinkage.of(counts, strength)
    gamma, theta = shrinkage.rows_at(g, t)
    return _estimate(shrinkage.rows, gamma, theta)


def per_state_log_ratios(
    space: StateSpace, alpha_rows: ArrayLike, beta_rows: ArrayLike
) -> NDArray[np.float64]:
    """log(down_i / up_i) over rows 1..D of per_state chains, rows on the last axis (shape
    S + (D,)): `models.chain.chain_log_ratios` with each row's own alpha_i, beta_i, for
    `models.exit.log_ruin_sum` over many chains; the parameters are not checked here."""
    alpha, beta = np.broadcast_arrays(
        np.asarray(alpha_rows, dtype=np.float64), np.asarray(beta_rows, dtype=np.float64)
    )
    tension, conflict, relaxation = row_log_ratios(alpha, beta)
    c = space.conflict_state
    ratios = np.empty_like(alpha)
    ratios[..., : c - 1] = tension[..., : c - 1]
    ratios[..., c - 1] = conflict[..., c - 1]
    ratios[..., c:] = relaxation[..., c:]
    return ratios


def _rows_of(name: str, values: ArrayLike, D: int) -> NDArray[np.float64]:
    array = np.asarray(values, dtype=np.float64)
    if array.shape != (D,):
        raise InvalidParameterError(name, array.shape, f"must hold one value per row 1..{D}")
    bad = np.flatnonzero(~((array >= 0.0) & (array <= 1.0)))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(
            f"{name}[{i + 1}]", float(array[i]), "must be a probability in [0, 1]"
        )
    return array


def per_state_bands(
    space: StateSpace,
    alpha_rows: ArrayLike,
    beta_rows: ArrayLike,
    p1: float,
    p2: float,
    p3: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The bands (up, down, stay) over states 0..D of the per_state chain: row 0 as eq. 10,
    row i (1..D) eq. 11's with alpha_i, beta_i (`alpha_rows[i - 1]`, `beta_rows[i - 1]`; row c
    uses their sum only). Row i's entries are those of `models.chain.chain_bands` at
    (alpha_i, beta_i), so with all rows equal the bands are the paper chain's, bit for bit.
    Rows are checked: a value outside [0, 1] or alpha_i + beta_i > 1 is an
    InvalidParameterError naming the row ("alpha[3]"), as is a row 0 not summing to 1."""
    D = space.n_intervals
    alpha = _rows_of("alpha", alpha_rows, D)
    beta = _rows_of("beta", beta_rows, D)
    over = np.flatnonzero(alpha + beta > 1.0 + ROW_SUM_TOLERANCE)
    if over.size:
        i = int(over[0])
        raise InvalidParameterError(
            f"beta[{i + 1}]",
            float(beta[i]),
            f"alpha + beta = {alpha[i] + beta[i]!r} exceeds 1 (alpha[{i + 1}] = {alpha[i]!r})",
        )
    row0 = _rows_of("p", [p1, p2, p3], 3)
    if abs(float(row0.sum()) - 1.0) > ROW_SUM_TOLERANCE:
        raise InvalidParameterError(
            "p3", float(row0[2]), f"row 0 sums to p1 + p2 + p3 = {float(row0.sum())!r}, not 1"
        )
    # Row r of the stack is the paper chain at row r + 1's parameters; its state r + 1 is the
    # per_state chain's row r + 1 (D x (D + 1) entries: nothing beside an O(D) solve).
    stacked = chain_bands(space, alpha, beta, row0[0], row0[1], row0[2])
    states = np.arange(1, D + 1)
    bands = tuple(np.concatenate((band[0, :1], band[states - 1, states])) for band in stacked)
    return bands[0], bands[1], bands[2]


def per_state_exit(
    space: StateSpace,
    alpha_rows: ArrayLike,
    beta_rows: ArrayLike,
    p1: float,
    p2: float,
    p3: float,
) -> ExitAnalysis:
    """h, 1 - h, t, g and the occupancy of the per_state chain (eq. 12-15) in O(D), by the
    birth-death solver that serves the paper chain."""
    up, down, _ = per_state_bands(space, alpha_rows, beta_rows, p1, p2, p3)
    return birth_death_exit_analysis(up, down, frame_period_s=space.frame_period_s)


@dataclass(frozen=True, slots=True)
class FamilyFit:
    """A family's fit to a vehicle's rows 1..D at its MLE."""

    log_likelihood: float
    """log L at the MLE over rows 1..D, the 2^-M constant of row c included."""
    n_parameters: int
    """The family's parameters the data identify."""
    bic: float
    """-2 log L + n_parameters ln n, n the transitions in rows 1..D (0 without data)."""


@dataclass(frozen=True, slots=True)
class FamilyComparison:
    """Both families' fits to one vehicle and the tests between them."""

    paper: FamilyFit
    """alpha, beta shared by all rows."""
    per_state: FamilyFit
    """alpha_i, beta_i per row (row c: gamma_c)."""
    n_transitions: int
    """n: the transitions out of rows 1..D, BIC's sample size."""
    lr_statistic: float
    """2 (log L_per_state - log L_paper) >= 0."""
    lr_df: int
    """per_state's identified parameters minus paper's."""
    lr_p_value: float
    """P(chi-square(lr_df) >= lr_statistic): approximate, and more so with row MLEs on the
    boundary or little data per row. 1 when lr_df = 0 (the two fits coincide then)."""
    preferred: Family
    """The family of lower BIC; a tie goes to paper."""


def _binomial_log_likelihood(
    successes: NDArray[np.int64] | int, trials: NDArray[np.int64] | int
) -> float:
    """sum of k ln(k / n) + (n - k) ln(1 - k / n), the binomial kernels at their MLEs (0
    where n = 0)."""
    k = np.asarray(successes, dtype=np.float64)
    n = np.asarray(trials, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        p = np.where(n > 0, k / np.where(n > 0, n, 1.0), 0.0)
    return float(np.sum(special.xlogy(k, p) + special.xlogy(n - k, 1.0 - p)))


def compare_families(counts: TransitionCounts) -> FamilyComparison:
    """log L, identified parameters and BIC of `paper` and `per_state` at their MLEs, the
    likelihood-ratio test of paper within per_state, and the family BIC prefers."""
    rows = row_counts(counts)
    conflict = np.arange(1, rows.n_rows + 1) == rows.conflict_state
    errors, deviations, totals = rows.errors, rows.errors + rows.delays, rows.totals
    constant = -_LOG_2 * float(rows.conflict_moves.sum())
    n = int(totals.sum())
    paper_log_l = (
        _binomial_log_likelihood(int(rows.deviations.sum()), n)
        + _binomial_log_likelihood(int(errors.sum()), int(deviations.sum()))
        + constant
    )
    paper_k = int(n > 0) + int(deviations.sum() > 0)
    per_state_log_l = (
        _binomial_log_likelihood(rows.deviations, totals)
        + _binomial_log_likelihood(errors[~conflict], deviations[~conflict])
        + constant
    )
    per_state_k = int((totals > 0).sum() + ((deviations > 0) & ~conflict).sum())
    log_n = math.log(n) if n > 0 else 0.0
    paper = FamilyFit(paper_log_l, paper_k, -2.0 * paper_log_l + paper_k * log_n)
    per_state = FamilyFit(
        per_state_log_l, per_state_k, -2.0 * per_state_log_l + per_state_k * log_n
    )
    statistic = max(0.0, 2.0 * (per_state_log_l - paper_log_l))
    df = per_state_k - paper_k
    p_value = float(special.chdtrc(df, statistic)) if df > 0 else 1.0
    return FamilyComparison(
        paper=paper,
        per_state=per_state,
        n_transitions=n,
        lr_statistic=statistic,
        lr_df=df,
        lr_p_value=p_value,
        preferred="per_state" if per_state.bic < paper.bic else "paper",
    )


@dataclass(frozen=True, slots=True)
class _Units:
    """One part's (vehicle, row) units: successes, trials, the vehicle's mean."""

    successes: NDArray[np.float64]
    trials: NDArray[np.float64]
    means: NDArray[np.float64]
    n_skipped: int


def _part_units(successes: NDArray[np.int64], trials: NDArray[np.int64]) -> _Units:
    """Units with data of a fleet's (vehicles x rows) successes and trials, each unit's mean
    at its vehicle's pooled ratio; a mean of 0 or 1, or a vehicle's only unit, is skipped."""
    seen = trials > 0
    units = seen.sum(axis=1)
    k_total, n_total = successes.sum(axis=1), trials.sum(axis=1)
    usable = (units >= 2) & (k_total > 0) & (k_total < n_total)
    keep = seen & usable[:, None]
    means = np.broadcast_to((k_total / np.where(n_total > 0, n_total, 1))[:, None], successes.shape)
    return _Units(
        successes[keep].astype(np.float64),
        trials[keep].astype(np.float64),
        means[keep].astype(np.float64),
        int(units[~usable].sum()),
    )


def _fit_strength(
    name: str, units: _Units, *, min_units: int, max_concentration: float
) -> StrengthFit:
    if units.successes.size < min_units:
        raise InvalidParameterError(
            name,
            int(units.successes.size),
            f"a per_state strength needs at least {min_units} (vehicle, row) units with data "
            f"({units.n_skipped} skipped: vehicle mean 0 or 1, or a vehicle's only row)",
        )

    def negative(log_s: float) -> float:
        s = math.exp(log_s)
        return -beta_binomial_log_likelihood(
            units.successes,
            units.trials,
            s * units.means,
            s * (1.0 - units.means),
            coefficients=False,
        )

    low, high = math.log(MIN_CONCENTRATION), math.log(max_concentration)
    result = optimize.minimize_scalar(
        negative, bounds=(low, high), method="bounded", options={"xatol": 1e-9}
    )
    best, value = float(result.x), float(result.fun)
    # The bounded search never evaluates its ends: an end wins unless the interior point
    # beats it by more than the rounding of the sum (the likelihood flattens toward the cap).
    for end in (low, high):
        at_end = negative(end)
        if at_end <= value + 1e-10 * (1.0 + abs(value)):
            best, value = end, at_end
    return StrengthFit(
        concentration=math.exp(best),
        log_likelihood=-value,
        n_units=int(units.successes.size),
        n_skipped=units.n_skipped,
        capped=bool(best >= high - 1e-6),
    )


def fit_per_state_strength(
    fleet: Sequence[TransitionCounts],
    *,
    min_units: int = MIN_UNITS,
    max_concentration: float = MAX_CONCENTRATION,
) -> PerStateStrength:
    """The empirical-Bayes strengths (s_g, s_t) of a fleet: each maximises the
    beta-binomial marginal likelihood of the (vehicle, row) units with data, each unit's mean
    held fixed at its vehicle's pooled MLE (gamma: k_i of n_i over rows 1..D; theta: A_i of
    A_i + B_i over rows other than c). Not `models.credibility.fit_beta_binomial`, which fits
    one mean for all units together with the concentration: here the concentration alone is
    fitted, a 1-D bounded search on the same likelihood. Fewer than `min_units` units for a
    part is an InvalidParameterError naming it ("gamma" or "theta"); vehicles under different
    state spaces, a ConfigMismatchError."""
    for counts in fleet[1:]:
        if counts.space != fleet[0].space:
            raise ConfigMismatchError(
                f"a strength is fitted under one state space: {counts.space} is not "
                f"{fleet[0].space}"
            )
    rows = [row_counts(counts) for counts in fleet]
    D = rows[0].n_rows if rows else 0
    shape = (len(rows), D)
    k = np.array([r.deviations for r in rows], dtype=np.int64).reshape(shape)
    n = np.array([r.totals for r in rows], dtype=np.int64).reshape(shape)
    errors = np.array([r.errors for r in rows], dtype=np.int64).reshape(shape)
    deviations = errors + np.array([r.delays for r in rows], dtype=np.int64).reshape(shape)
    # Row c has no theta: its A and B are 0 by the classification, so it is never a unit.
    return PerStateStrength(
        gamma=_fit_strength(
            "gamma",
            _part_units(k, n),
            min_units=min_units,
            max_concentration=max_concentration,
        ),
        theta=_fit_strength(
            "theta",
            _part_units(errors, deviations),
            min_units=min_units,
            max_concentration=max_concentration,
        ),
    )
