"""Goodness of fit of the paper's chain and drift of a vehicle's behaviour
(docs/model.md, section 13).

Cells. Each transition out of a row i in 1..D goes down (j < i), stays (j = i) or goes up
(j > i; from D the crash D+1 is "up"): a jump of more than one state is merged into its
direction's adjacent cell, exactly as `models.fitting.classify_transitions` classifies it.
Row i then holds three counts O_i = (down, stay, up) with total n_i, and the paper's chain
(eq. 10-11) gives them the probabilities

    tension rows i < c:      (alpha,      beta,      1 - gamma)
    conflict row c:          (gamma / 2,  1 - gamma, gamma / 2)
    relaxation rows i > c:   (1 - gamma,  beta,      alpha),      gamma = alpha + beta.

Goodness of fit. The paper's chain (two parameters shared by all rows) is tested against the
saturated chain (each row its own three probabilities) by the likelihood-ratio (G) test

    G = 2 sum_i sum_k O_ik ln(O_ik / E_ik),    E_ik = n_i p_ik(alpha, beta),   0 ln 0 = 0,

with alpha, beta the MLE of `models.fitting.fit_alpha_beta`, and Pearson's
X^2 = sum (O - E)^2 / E over the cells with E > 0 beside it. A fitted probability is zero only
where its counts are (alpha = 0 iff A = 0, ...), so E = 0 implies O = 0 and G stays finite.
When A + B = 0 only gamma is determined; the expected counts then split gamma as
alpha = beta = gamma / 2, and neither G nor X^2 depends on the split (the cells concerned
hold no counts and their expectations add up to n_i gamma whatever the split).

Degrees of freedom: df = 2 x (rows with data) - (paper parameters the data identify), the
parameters being 2, or 1 (gamma alone) when A + B = 0, which includes the case where only row
c has data. The p-value is chi-square(df), unless more than 20% of the expected cells in the
rows with data are below 5 (cells with E = 0 included: they are a fit on the boundary, where
the chi-square approximation is not to be trusted either); then it is a parametric bootstrap:
each row with data is redrawn B times, multinomially given its total n_i, from the fitted
chain; alpha and beta are refitted on every replicate (`models.fitting.gamma_share_mle`) and
G* recomputed, and

    p = (1 + #{G* >= G}) / (B + 1),

all replicates at once (one multinomial draw of shape B x rows x 3; no loop over replicates).
Ties to rounding count as ties: G* >= G - 1e-10 (1 + G).

Not applicable is a result, not None: without any transition out of rows 1..D, or when df = 0
(one tension or relaxation row with data, which two parameters fit exactly), the p-value is
NaN, `p_value_method` is "none" and `undefined_reason` says why.

Residuals are Pearson's, r = (O - E) / sqrt(E) (0 where E = 0, as O = 0 there), so that
X^2 = sum r^2; `GoodnessOfFit.worst_rows` ranks the rows by their contribution to G.

Drift. `homogeneity_test` compares two count matrices (the older and newer halves of a
vehicle's trips, `split_halves`) row by row: per row i a 2 x 3 table of the merged cells,
E_hk = n_h P_k / n with P_k the pooled count of cell k, and

    G = 2 sum_i sum_h sum_k O_hik ln(O_hik / E_hik),
    df = sum over rows with data in both halves of (cells with pooled count > 0) - 1,

p-value from chi-square(df). A row with data in one half only says nothing about a change
(its table's expectations equal its counts, G_i = 0) and is left out of G and df; such rows
are listed in `rows_in_one_half`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special

from models.counts import TransitionCounts
from models.errors import InvalidParameterError
from models.fitting import AlphaBetaFit, classify_transitions, fit_alpha_beta, gamma_share_mle

#: Expected cells below this count are "small" (Cochran's rule).
SMALL_EXPECTED = 5.0
#: More than this share of small expected cells sends the p-value to the bootstrap.
MAX_SMALL_SHARE = 0.2
#: Default number of bootstrap replicates.
DEFAULT_BOOTSTRAP = 999

#: Roles of the cells in the likelihood: A errors, B delays, M moves out of c, N intended.
_ERROR, _DELAY, _CONFLICT_MOVE, _INTENDED = 0, 1, 2, 3

PValueMethod = Literal["chi_square", "bootstrap", "none"]
RowRole = Literal["tension", "conflict", "relaxation"]


def _count_matrix(matrix: ArrayLike, name: str) -> NDArray[np.int64]:
    """A (D+3) x (D+3) matrix of counts >= 0 that never leaves rows 1..D for T, checked."""
    array = np.asarray(matrix)
    if array.ndim != 2 or array.shape[0] != array.shape[1] or array.shape[0] < 4:
        raise InvalidParameterError(name, array.shape, "must be a (D+3) x (D+3) matrix, D >= 1")
    if array.dtype.kind not in "iub":
        raise InvalidParameterError(name, str(array.dtype), "must hold integers")
    counts = array.astype(np.int64)
    if (counts < 0).any():
        i, j = (int(v) for v in np.argwhere(counts < 0)[0])
        raise InvalidParameterError(f"{name}[{i}][{j}]", int(counts[i, j]), "must be >= 0")
    D = counts.shape[0] - 3
    to_terminal = counts[1 : D + 1, D + 2]
    if to_terminal.any():
        i = int(np.flatnonzero(to_terminal)[0]) + 1
        raise InvalidParameterError(
            f"{name}[{i}][{D + 2}]", int(to_terminal[i - 1]), "must be 0: trips end from 0 only"
        )
    return counts


def direction_cells(matrix: ArrayLike) -> NDArray[np.int64]:
    """The D x 3 counts (down, stay, up) of rows 1..D of a (D+3) x (D+3) count matrix.

    Row i's "down" sums columns 0..i-1 and its "up" columns i+1..D+1 (the crash included), so
    that a jump is merged into its direction's adjacent cell; the terminal column is never
    reached from these rows (a `TransitionCounts` guarantees it; a bare matrix is checked).
    """
    counts = _count_matrix(matrix, "transition_counts")
    D = counts.shape[0] - 3
    transient = counts[1 : D + 1, : D + 2]
    rows = np.arange(1, D + 1)[:, None]
    cols = np.arange(D + 2)[None, :]
    cells = np.empty((D, 3), dtype=np.int64)
    cells[:, 0] = np.where(cols < rows, transient, 0).sum(axis=1)
    cells[:, 1] = transient[np.arange(D), np.arange(1, D + 1)]
    cells[:, 2] = np.where(cols > rows, transient, 0).sum(axis=1)
    return cells


def _cell_roles(D: int, conflict_state: int) -> NDArray[np.intp]:
    """D x 3 roles of the cells (down, stay, up) of rows 1..D (the table of the module doc)."""
    roles = np.empty((D, 3), dtype=np.intp)
    c = conflict_state
    roles[: c - 1] = (_ERROR, _DELAY, _INTENDED)
    roles[c - 1] = (_CONFLICT_MOVE, _INTENDED, _CONFLICT_MOVE)
    roles[c:] = (_INTENDED, _DELAY, _ERROR)
    return roles


def _role_probabilities(
    alpha: ArrayLike, beta: ArrayLike, rest: float | None = None
) -> NDArray[np.float64]:
    """(..., 4) probabilities of one transition of each role: alpha, beta, gamma/2, 1-gamma.

    `rest` is 1 - gamma where the caller knows it exactly (N / n at the MLE): 1 - (alpha +
    beta) rounds a gamma within 1e-16 of 1 to a probability of 0, and a G of infinity."""
    alpha_arr, beta_arr = np.broadcast_arrays(
        np.asarray(alpha, dtype=np.float64), np.asarray(beta, dtype=np.float64)
    )
    gamma = alpha_arr + beta_arr
    stay = np.maximum(0.0, 1.0 - gamma) if rest is None else np.full_like(gamma, rest)
    return np.stack((alpha_arr, beta_arr, 0.5 * gamma, stay), axis=-1)


def _g_statistic(
    observed: NDArray[np.int64] | NDArray[np.float64], expected: NDArray[np.float64]
) -> NDArray[np.float64]:
    """2 sum O ln(O / E) over the last two axes (0 ln 0 = 0), clipped at 0 against rounding."""
    positive = observed > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(
            positive, observed * np.log(np.where(positive, observed, 1) / expected), 0.0
        )
    g: NDArray[np.float64] = np.maximum(0.0, 2.0 * terms.sum(axis=(-2, -1)))
    return g


@dataclass(frozen=True, slots=True)
class RowFit:
    """Observed and fitted moves of one row i in 1..D; cells ordered (down, stay, up)."""

    row: int
    """The state i."""
    role: RowRole
    """Tension (i < c), conflict (i = c) or relaxation (i > c)."""
    observed: tuple[int, int, int]
    """O_i: transitions down, stays, transitions up (jumps merged by direction)."""
    expected: tuple[float, float, float]
    """E_i = n_i p_i(alpha, beta) under the fitted paper chain."""
    residuals: tuple[float, float, float]
    """Pearson residuals (O - E) / sqrt(E); 0 where E = 0 (O = 0 there)."""
    g_contribution: float
    """2 sum_k O_ik ln(O_ik / E_ik): this row's share of G."""

    @property
    def n_transitions(self) -> int:
        """n_i, the transitions out of this row."""
        return sum(self.observed)


@dataclass(frozen=True, slots=True)
class GoodnessOfFit:
    """The G-test of the paper's chain against the saturated chain on rows 1..D."""

    g_statistic: float
    """G = 2 sum O ln(O / E) over the cells of rows 1..D; 0 without data."""
    pearson_x2: float
    """Pearson's X^2 = sum (O - E)^2 / E over the cells with E > 0."""
    df: int
    """2 x (rows with data) - n_parameters."""
    p_value: float
    """P(G >= observed G) under the paper's chain; NaN when `p_value_method` is "none"."""
    p_value_method: PValueMethod
    """"chi_square", "bootstrap" (more than 20% of expected cells below 5) or "none"."""
    n_parameters: int
    """Paper parameters the data identify: 2, 1 (gamma only, A + B = 0) or 0 (no data)."""
    n_bootstrap: int
    """Replicates behind a bootstrap p-value; 0 otherwise."""
    small_expected_share: float
    """Share of the expected cells in rows with data below 5; NaN without data."""
    alpha: float
    """The alpha the expected counts use (the MLE; gamma / 2 when A + B = 0; NaN: no data)."""
    beta: float
    """The beta the expected counts use (as alpha)."""
    rows: tuple[RowFit, ...]
    """Every row 1..D in order, rows without data included (all zeros)."""
    undefined_reason: str | None = None
    """Why there is no p-value (no data, or df = 0); None when there is one."""

    @property
    def rows_with_data(self) -> tuple[RowFit, ...]:
        """The rows with at least one transition."""
        return tuple(row for row in self.rows if row.n_transitions > 0)

    def worst_rows(self, n: int = 3) -> tuple[RowFit, ...]:
        """The `n` rows with data contributing most to G, largest first (ties: lower row)."""
        if n < 0:
            raise InvalidParameterError("n", n, "must be >= 0")
        ranked = sorted(self.rows_with_data, key=lambda row: (-row.g_contribution, row.row))
        return tuple(ranked[:n])


def goodness_of_fit(
    counts: TransitionCounts,
    *,
    seed: int | np.random.SeedSequence,
    n_bootstrap: int = DEFAULT_BOOTSTRAP,
    fit: AlphaBetaFit | None = None,
) -> GoodnessOfFit:
    """The G-test of the paper's chain on `counts` (module docstring), with Pearson's X^2.

    `seed` (an int or a `SeedSequence`) seeds the PCG64 generator of the bootstrap, which only
    runs when the expected counts are too small for the chi-square; `fit` is the
    `fit_alpha_beta` of these counts if the caller has it already (it is computed otherwise).
    """
    if isinstance(n_bootstrap, bool) or not isinstance(n_bootstrap, int) or n_bootstrap < 1:
        raise InvalidParameterError("n_bootstrap", n_bootstrap, "must be an integer >= 1")
    space = counts.space
    D, c = space.n_intervals, space.conflict_state
    observed = direction_cells(counts.matrix)
    if fit is None:
        fit = fit_alpha_beta(classify_transitions(counts.matrix, c))
    totals = observed.sum(axis=1)
    with_data = totals > 0
    roles = _cell_roles(D, c)
    role_names: tuple[RowRole, ...] = tuple(
        "tension" if i < c else "conflict" if i == c else "relaxation" for i in range(1, D + 1)
    )
    if not with_data.any():
        zero_rows = tuple(
            RowFit(i + 1, role_names[i], (0, 0, 0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)
            for i in range(D)
        )
        return GoodnessOfFit(
            g_statistic=0.0,
            pearson_x2=0.0,
            df=0,
            p_value=math.nan,
            p_value_method="none",
            n_parameters=0,
            n_bootstrap=0,
            small_expected_share=math.nan,
            alpha=math.nan,
            beta=math.nan,
            rows=zero_rows,
            undefined_reason="no transitions out of rows 1..D: nothing to test",
        )
    if fit.alpha.identifiable:
        alpha, beta, n_parameters = fit.alpha.value, fit.beta.value, 2
    else:  # A + B = 0: gamma alone is determined; G and X^2 do not depend on the split
        alpha = beta = 0.5 * fit.gamma.value
        n_parameters = 1
    directions = fit.directions
    moves = directions.errors + directions.delays + directions.conflict_moves
    probabilities = _role_probabilities(
        alpha, beta, directions.intended / (moves + directions.intended)
    )[roles]
    expected = totals[:, None] * probabilities
    g_rows = _g_statistic(observed[:, None, :], expected[:, None, :])
    g_statistic = float(g_rows.sum())
    positive = expected > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        residuals = np.where(positive, (observed - expected) / np.sqrt(expected), 0.0)
    pearson_x2 = float((residuals**2).sum())
    df = 2 * int(with_data.sum()) - n_parameters
    small_share = float((expected[with_data] < SMALL_EXPECTED).mean())
    rows = tuple(
        RowFit(
            row=i + 1,
            role=role_names[i],
            observed=(int(observed[i, 0]), int(observed[i, 1]), int(observed[i, 2])),
            expected=(float(expected[i, 0]), float(expected[i, 1]), float(expected[i, 2])),
            residuals=(float(residuals[i, 0]), float(residuals[i, 1]), float(residuals[i, 2])),
            g_contribution=float(g_rows[i]),
        )
        for i in range(D)
    )
    p_value, method, replicates_used, reason = _p_value(
        g_statistic,
        df,
        small_share,
        totals[with_data],
        probabilities[with_data],
        roles[with_data],
        n_bootstrap=n_bootstrap,
        seed=seed,
    )
    return GoodnessOfFit(
        g_statistic=g_statistic,
        pearson_x2=pearson_x2,
        df=df,
        p_value=p_value,
        p_value_method=method,
        n_parameters=n_parameters,
        n_bootstrap=replicates_used,
        small_expected_share=small_share,
        alpha=alpha,
        beta=beta,
        rows=rows,
        undefined_reason=reason,
    )


def _p_value(
    g_statistic: float,
    df: int,
    small_share: float,
    totals: NDArray[np.int64],
    probabilities: NDArray[np.float64],
    roles: NDArray[np.intp],
    *,
    n_bootstrap: int,
    seed: int | np.random.SeedSequence,
) -> tuple[float, PValueMethod, int, str | None]:
    """(p-value, method, replicates, reason for none) by the rule of the module docstring."""
    if df == 0:
        reason = (
            "df = 0: one tension or relaxation row has data, and the two paper parameters "
            "fit it exactly"
        )
        return math.nan, "none", 0, reason
    if small_share <= MAX_SMALL_SHARE:
        return float(special.chdtrc(df, g_statistic)), "chi_square", 0, None
    replicates = bootstrap_g_statistics(
        totals, probabilities, roles, n_bootstrap=n_bootstrap, seed=seed
    )
    exceed = np.count_nonzero(replicates >= g_statistic - 1e-10 * (1.0 + g_statistic))
    return (1.0 + exceed) / (n_bootstrap + 1.0), "bootstrap", n_bootstrap, None


def bootstrap_g_statistics(
    totals: ArrayLike,
    probabilities: ArrayLike,
    roles: ArrayLike,
    *,
    n_bootstrap: int,
    seed: int | np.random.SeedSequence,
) -> NDArray[np.float64]:
    """G* of `n_bootstrap` parametric replicates, all at once.

    Row r (of R rows with data) is redrawn multinomially with `totals[r]` transitions and cell
    probabilities `probabilities[r]` (R x 3); `roles[r]` (R x 3; 0 error, 1 delay, 2 move out of
    c, 3 intended) says what each cell counts toward in the refit. Each replicate's alpha and
    beta are refitted in closed form (`gamma_share_mle`; alpha = beta = gamma / 2 where
    A* + B* = 0, which leaves G* unchanged) and its G* recomputed. Returns shape (B,).
    """
    n = np.asarray(totals, dtype=np.int64)
    p = np.asarray(probabilities, dtype=np.float64)
    role_index = np.asarray(roles, dtype=np.intp)
    rng = np.random.Generator(np.random.PCG64(seed))
    draws = rng.multinomial(n, p, size=(n_bootstrap, n.size))  # (B, R, 3)
    one_hot = (role_index[..., None] == np.arange(4)).astype(np.float64)  # (R, 3, 4)
    # A matrix product: exact, as the counts are integers far below 2**53.
    role_totals = draws.reshape(n_bootstrap, -1).astype(np.float64) @ one_hot.reshape(-1, 4)
    gamma, w = gamma_share_mle(*np.moveaxis(role_totals, -1, 0))
    w = np.where(np.isnan(w), 0.5, w)
    fitted = _role_probabilities(gamma * w, gamma * (1.0 - w))  # (B, 4)
    expected = n[None, :, None] * fitted[:, role_index]  # (B, R, 3)
    return _g_statistic(draws, expected)


@dataclass(frozen=True, slots=True)
class Homogeneity:
    """The saturated-rows homogeneity (drift) test between two count matrices."""

    g_statistic: float
    """G = 2 sum O ln(O / E) over the 2 x 3 tables of the rows with data in both halves."""
    pearson_x2: float
    """Pearson's X^2 over the same cells (those with E > 0)."""
    df: int
    """Sum over those rows of (cells with a pooled count > 0) - 1."""
    p_value: float
    """chi-square(df) p-value of G; NaN when df = 0 (no row to compare)."""
    rows_compared: tuple[int, ...]
    """The rows (1..D) with data in both halves."""
    rows_in_one_half: tuple[int, ...]
    """Rows with data in one half only: no evidence of change, left out of G and df."""
    row_g_statistics: tuple[float, ...]
    """Each row's G (0 for rows not compared), rows 1..D in order."""


def homogeneity_test(older: ArrayLike, newer: ArrayLike) -> Homogeneity:
    """Whether two count matrices (D+3 square, same D) move alike in rows 1..D.

    The cells are the merged (down, stay, up) of `direction_cells`, which do not depend on the
    conflict state, so none is asked for.
    """
    first = direction_cells(_count_matrix(older, "older"))
    second = direction_cells(_count_matrix(newer, "newer"))
    if first.shape != second.shape:
        raise InvalidParameterError(
            "newer", second.shape[0] + 3, f"has another D than older ({first.shape[0] + 3} states)"
        )
    tables = np.stack((first, second), axis=1)  # (D, 2, 3)
    half_totals = tables.sum(axis=2)  # (D, 2)
    pooled = tables.sum(axis=1)  # (D, 3)
    row_totals = half_totals.sum(axis=1)
    both = (half_totals > 0).all(axis=1)
    one = (half_totals > 0).any(axis=1) & ~both
    with np.errstate(divide="ignore", invalid="ignore"):
        expected = np.where(
            row_totals[:, None, None] > 0,
            half_totals[:, :, None] * pooled[:, None, :] / row_totals[:, None, None],
            0.0,
        )
        row_g = np.where(both, _g_statistic(tables, expected), 0.0)
        pearson_cells = np.where(expected > 0, (tables - expected) ** 2 / expected, 0.0)
    pearson = float(pearson_cells[both].sum())
    df = int(((pooled[both] > 0).sum(axis=1) - 1).sum())
    g_statistic = float(row_g.sum())
    p_value = float(special.chdtrc(df, g_statistic)) if df > 0 else math.nan
    rows = np.arange(1, first.shape[0] + 1)
    return Homogeneity(
        g_statistic=g_statistic,
        pearson_x2=pearson,
        df=df,
        p_value=p_value,
        rows_compared=tuple(int(i) for i in rows[both]),
        rows_in_one_half=tuple(int(i) for i in rows[one]),
        row_g_statistics=tuple(float(v) for v in row_g),
    )


@dataclass(frozen=True, slots=True, eq=False)
class TripHalves:
    """A vehicle's trips cut into an older and a newer half (`split_halves`)."""

    older: NDArray[np.int64]
    """Sum of the count matrices of the older trips."""
    newer: NDArray[np.int64]
    """Sum of the count matrices of the newer trips."""
    n_older_trips: int
    """Trips in the older half (the first ones recorded)."""
    n_newer_trips: int
    """Trips in the newer half."""


def transitions_out_of_rows(trip_matrices: NDArray[np.int64]) -> NDArray[np.int64]:
    """t_k, the transitions out of rows 1..D of each trip of an n x (D+3) x (D+3) stack: what
    the drift test's halves are cut by."""
    D = trip_matrices.shape[-1] - 3
    counted: NDArray[np.int64] = trip_matrices[:, 1 : D + 1, :].sum(axis=(1, 2), dtype=np.int64)
    return counted


def older_half_threshold(total_transitions: int) -> int:
    """H = ceil(S / 2): the older half runs to the first trip whose running sum of
    transitions out of rows 1..D reaches H (2 s_k >= S, without doubling s_k)."""
    return (total_transitions + 1) // 2


def split_halves(trip_matrices: Sequence[ArrayLike] | NDArray[np.int64]) -> TripHalves:
    """Cut trips, in recorded order and whole, into halves by transitions out of rows 1..D.

    With t_k the transitions out of rows 1..D of trip k, S their sum and s_k the running sum,
    the older half is trips 0..K with K the first k where 2 s_k >= S (the cumulative count
    first reaches half); the newer half is the rest. The trip that crosses the middle goes to
    the older half, so the halves differ by at most that trip's count. Without any such
    transition (S = 0) every trip is older and the newer half is empty. Takes a sequence of
    (D+3) x (D+3) matrices or one n x (D+3) x (D+3) array (cheaper: no stacking).
    """
    stacked = np.asarray(trip_matrices) if isinstance(trip_matrices, np.ndarray) else None
    if stacked is None:
        if len(trip_matrices) == 0:
            raise InvalidParameterError("trip_matrices", 0, "needs at least one trip")
        try:  # one C-level copy into an n x (D+3) x (D+3) array
            stacked = np.asarray(trip_matrices)
        except ValueError as error:
            raise InvalidParameterError(
                "trip_matrices", len(trip_matrices), "must all have one shape"
            ) from error
    if stacked.ndim != 3 or stacked.shape[0] == 0 or stacked.shape[1] != stacked.shape[2]:
        raise InvalidParameterError(
            "trip_matrices", stacked.shape, "must be n >= 1 square (D+3) x (D+3) matrices"
        )
    if stacked.dtype.kind not in "iub":
        raise InvalidParameterError("trip_matrices", str(stacked.dtype), "must hold integers")
    running = np.cumsum(transitions_out_of_rows(stacked))
    total = int(running[-1])
    reached = running >= older_half_threshold(total)
    cut = int(np.argmax(reached)) + 1 if total > 0 else stacked.shape[0]
    older = stacked[:cut].sum(axis=0, dtype=np.int64)
    newer = stacked[cut:].sum(axis=0, dtype=np.int64)
    return TripHalves(
        older=older, newer=newer, n_older_trips=cut, n_newer_trips=stacked.shape[0] - cut
    )
