"""Elasticities of the accident probability h(0) in the chain's parameters (eq. 10-15).

For theta in (alpha, beta, p0, p3) the elasticity is d log h(0) / d log theta: the relative
change of the accident probability per trip for a relative change of theta, at a point of the
parameter set, exactly (no finite differences).

**The linear system.** h solves (I - Q) h = r on the transient states 0..D (Q the transient
block of eq. 11, r the one-step crash probabilities), so (I - Q) dh = dQ h + dr. With u_i, d_i the
chain's up and down bands (`RiskChain.up`, `RiskChain.down`) each row of the transition matrix
sums to 1, so its derivative sums to 0 and

    (dQ h + dr)_i = du_i (h(i+1) - h(i)) - dd_i (h(i) - h(i-1)),    h(-1) = h(T) = 0, h(D+1) = 1;

a change of a stay probability alone moves no h. Row 0 of (I - Q)^{-1} is N_0i, the expected
visits to i per trip, so dh(0) = sum_i N_0i (dQ h + dr)_i. On a birth-death chain the flux
across each edge balances, u_i (h(i+1) - h(i)) = d_i (h(i) - h(i-1)), and
N_0i d_i (h(i) - h(i-1)) = h(0) s(i) with s(i) = 1 - h(i) = P_i(the trip ends before an
accident) (by reversibility). Hence

    d log h(0) = sum_{i=0}^{D} s(i) (d log u_i - d log d_i),                        (S1)

which is also the derivative of the gambler's-ruin form h(0) = 1 / sum_j prod_{i<j} d_i / u_i
(`models.exit.exit_probabilities_from_zero`). No solve is needed beyond the exit solver's.

**dQ and dr per parameter** (eq. 10-11; keep = 1 - gamma, which is the stay of row c):

* p0 moves only row 0: u_0 = (1 - p3)(1 - p0) down by (1 - p3), p1 up by as much.
* p3 moves only row 0: u_0 down by (1 - p0), p1 down by p0, d_0 = p3 (to T) up by 1.
* alpha: in tension rows 1..c-1 d_i = alpha up by 1, u_i = keep down by 1; in row c both
  u_c = d_c = gamma / 2 up by 1/2; in relaxation rows c+1..D u_i = alpha up by 1 (for i = D
  that is dr) and d_i = keep down by 1.
* beta: keep down by 1 where it is a band (tension u_i, relaxation d_i); row c as for alpha.

In row c the up and down probabilities stay equal, so it does not count in (S1). With
q_k = s(k) / s(0) = P_k(reach state 0 before the accident), which no row-0 parameter moves,
(S1) gives

    d log h(0) / d log p0    = -s(0) p0 / (1 - p0)
    d log h(0) / d log p3    = -s(0) / (1 - p3)
    d log h(0) / d log alpha = s(0) (1 + alpha / keep) B
    d log h(0) / d log beta  = s(0) (beta / keep) B

with the balance B = sum_{k=c+1}^{D} q_k - sum_{k=1}^{c-1} q_k (relaxation rows minus tension).

Through alpha and beta, h(0) depends only on r = alpha / keep (the down/up ratio is r in every
tension row and 1 / r in every relaxation row), so (1 - beta) e_beta = beta e_alpha, and the
rescaling (alpha, beta) -> t (alpha, beta) has elasticity e_alpha + e_beta = s(0) B / keep. B,
and with it e_alpha and e_beta, has no fixed sign: raising r makes each relaxation row likelier
to step up and each tension row likelier to step back. With no tension rows (c = 1) e_alpha >= 0,
with no relaxation rows (c = D) e_alpha <= 0, strictly when D > 1, p3 > 0 and (for c = D)
alpha > 0; in between the sign depends on the point. e_p0 and e_p3 are never positive.

**Accuracy.** s(0) and the q_k come from one run of the subtraction-free exit solver on rows
1..D (`models.exit.birth_death_exit_analysis`), each to a few D machine epsilons relative,
and none of the formulas divides by h(0): e_p0 and e_p3 are as accurate, and so are e_alpha
and e_beta relative to the sum of the magnitudes of their terms (a B near 0 is a difference of
the two sums; its absolute error is a few D epsilons of either). The elasticities stay finite
and exact where h(0) itself is far below 1e-50, and where it has flushed to 0 below the float64
range.

**Edge cases.** Where the accident cannot be reached from state 0 (some up band is 0: p0 = 1,
p3 = 1, gamma = 0, keep = 0 with c > 1, alpha = 0 with c < D) h(0) = 0 and its logarithm has
no derivative: every elasticity is NaN and `accident_reachable` is false, decided from the
structure of the chain, as in `models.exit`. At a boundary of the parameter set that leaves
the accident reachable the value is the derivative of h(0) as the rational function it is,
i.e. the one-sided derivative from inside: an elasticity in a parameter at 0 is 0, and at
gamma = 1 (reachable only with c = 1) B / keep tends to q_c / alpha as keep -> 0 (the rows
above c have no way down), so e_alpha = s(0) q_c and e_beta = s(0) q_c beta / alpha.

Many traffic items (the same alpha, beta, p3 and one p0 each) share the solve on rows 1..D:
`h0_elasticities_over_p0` costs one exit analysis and O(1) per item.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.chain import RiskChain, row0_probabilities
from models.errors import InvalidParameterError
from models.exit import birth_death_exit_analysis
from models.states import StateSpace


@dataclass(frozen=True, slots=True)
class H0Elasticities:
    """d log h(0) / d log theta for theta in (alpha, beta, p0, p3), at one point.

    Each is NaN when the accident cannot be reached from state 0 (`accident_reachable`).
    """

    alpha: float
    """d log h(0) / d log alpha, beta fixed; no fixed sign (see `models.sensitivity`)."""
    beta: float
    """d log h(0) / d log beta, alpha fixed; beta / (1 - beta) times the alpha elasticity."""
    p0: float
    """d log h(0) / d log p0, p3 fixed; -(1 - h(0)) p0 / (1 - p0), never positive."""
    p3: float
    """d log h(0) / d log p3, p0 fixed; -(1 - h(0)) / (1 - p3), never positive."""
    h0: float
    """h(0) at the point, as `models.exit.exit_analysis` computes it."""
    accident_reachable: bool
    """Whether the accident can be reached from state 0 (decided from the structure)."""


@dataclass(frozen=True, slots=True)
class H0ElasticitiesOverP0:
    """`H0Elasticities` at several values of p0 (one per traffic item), element by element."""

    alpha: NDArray[np.float64]
    """d log h(0) / d log alpha at each p0."""
    beta: NDArray[np.float64]
    """d log h(0) / d log beta at each p0."""
    p0: NDArray[np.float64]
    """d log h(0) / d log p0 at each p0."""
    p3: NDArray[np.float64]
    """d log h(0) / d log p3 at each p0."""
    h0: NDArray[np.float64]
    """h(0) at each p0."""
    accident_reachable: NDArray[np.bool_]
    """Whether the accident can be reached from state 0 at each p0."""

    def item(self, index: int) -> H0Elasticities:
        """The elasticities at the `index`-th value of p0."""
        return H0Elasticities(
            alpha=float(self.alpha[index]),
            beta=float(self.beta[index]),
            p0=float(self.p0[index]),
            p3=float(self.p3[index]),
            h0=float(self.h0[index]),
            accident_reachable=bool(self.accident_reachable[index]),
        )


def h0_elasticities(
    space: StateSpace, *, alpha: float, beta: float, p0: float, p3: float
) -> H0Elasticities:
    """d log h(0) / d log theta for theta in (alpha, beta, p0, p3) of the chain of eq. 10-11.

    The parameters are validated as by `RiskChain.from_parameters`.
    """
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    p0_values = np.array([float(p0)])
    return _elasticities(chain, p0_values, np.array([chain.p2])).item(0)


def h0_elasticities_over_p0(
    space: StateSpace, p0: ArrayLike, *, alpha: float, beta: float, p3: float
) -> H0ElasticitiesOverP0:
    """`h0_elasticities` at each of a non-empty 1-D array of p0 values, with one exit solve."""
    p0_values = np.asarray(p0, dtype=np.float64)
    if p0_values.ndim != 1 or p0_values.size == 0:
        raise InvalidParameterError("p0", p0_values.shape, "must be a non-empty 1-D array")
    bad = np.flatnonzero(~((p0_values >= 0.0) & (p0_values <= 1.0)))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(
            f"p0[{i}]", float(p0_values[i]), "must be a probability in [0, 1]"
        )
    # Rows 1..D do not depend on p0: the chain at the first value validates and holds them.
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=float(p0_values[0]), p3=p3)
    p2 = np.array([row0_probabilities(value, chain.p3)[1] for value in p0_values.tolist()])
    return _elasticities(chain, p0_values, p2)


def _elasticities(
    chain: RiskChain, p0: NDArray[np.float64], p2: NDArray[np.float64]
) -> H0ElasticitiesOverP0:
    """The formulas of the module docstring; `p2` is u_0 at each `p0` (row 0 of `chain` unused)."""
    D, c = chain.space.n_intervals, chain.space.conflict_state
    # Rows 1..D alone, with "down" from state 1 as the exit to state 0.
    upper = birth_death_exit_analysis(chain.up[1:], chain.down[1:])
    a1 = float(upper.exit_probability[0])  # P_1(accident before state 0)
    q = upper.safe_probability[:D]  # q[k - 1] = P_k(state 0 before the accident), k = 1..D
    p3 = chain.p3
    reachable = (p2 > 0.0) & bool(upper.accident_reachable[0])
    n = p0.size
    nan = np.full(n, math.nan)
    if not reachable.any():
        return _frozen(nan, nan.copy(), nan.copy(), nan.copy(), np.zeros(n), reachable)

    # Row 0 as the exit solver eliminates it: the pivot is the probability that a visit to 0
    # is its last one (to T, or to 1 and on to the accident).
    pivot = p3 + p2 * a1
    h0 = np.zeros(n)
    np.divide(p2 * a1, pivot, out=h0, where=pivot > 0.0)
    safe0 = np.zeros(n)  # s(0); 0 where p3 = 0 (no trip ends)
    np.divide(p3, pivot, out=safe0, where=reachable & (p3 > 0.0))

    keep = float(chain.stay[c])  # 1 - gamma, as the chain's bands hold it
    balance = float(q[c:].sum() - q[: c - 1].sum())  # B: relaxation rows minus tension rows
    if keep > 0.0:
        balance_per_keep = balance / keep
    elif c < D:  # gamma = 1: reachable only with c = 1, and the rows above c never step down
        balance_per_keep = float(q[c - 1]) / chain.alpha
    else:
        balance_per_keep = 0.0
    e_alpha = safe0 * (balance + chain.alpha * balance_per_keep)
    e_beta = safe0 * (chain.beta * balance_per_keep)
    free = np.zeros(n)  # p0 / (1 - p0) where p0 < 1 (p0 = 1 is unreachable)
    np.divide(p0, 1.0 - p0, out=free, where=p0 < 1.0)
    e_p0 = 0.0 - safe0 * free  # 0.0 - x: +0.0, not -0.0, where s(0) = 0
    e_p3 = 0.0 - safe0 / (1.0 - p3)
    return _frozen(
        np.where(reachable, e_alpha, nan),
        np.where(reachable, e_beta, nan),
        np.where(reachable, e_p0, nan),
        np.where(reachable, e_p3, nan),
        h0,
        reachable,
    )


def _frozen(
    alpha: NDArray[np.float64],
    beta: NDArray[np.float64],
    p0: NDArray[np.float64],
    p3: NDArray[np.float64],
    h0: NDArray[np.float64],
    reachable: NDArray[np.bool_],
) -> H0ElasticitiesOverP0:
    for values in (alpha, beta, p0, p3, h0, reachable):
        values.flags.writeable = False
    return H0ElasticitiesOverP0(
        alpha=alpha, beta=beta, p0=p0, p3=p3, h0=h0, accident_reachable=reachable
    )
