"""Exit distribution and exit time of the risk chain (eq. 12-15; docs/model.md, section 5).

* h(x) = P_x(T_accident < T_terminal), with h(D+1) = 1 and h(T) = 0 (eq. 12-13).
* The expected trip length t(x) = E_x[min(T_accident, T_terminal)] in frames.
* g(x) = E_x(T_accident) (eq. 14-15). Eq. 14 has no finite solution while T is absorbing, so a
  finished trip starts the next one (T -> 0 with probability 1) and g counts the frames until
  the first accident over a sequence of trips. By the renewal argument

      g(x) = t(x) + (1 - h(x)) (1 + g(0)),    g(0) = (t(0) + 1 - h(0)) / h(0),

  which for x = 0 is Wald's identity over trips, g(0) = L / h(0) + 1 / h(0) - 1 with
  L = t(0). The renewal system itself is near-singular when accidents are rare, so it is never
  solved directly; h, 1 - h and t come from a subtraction-free O(D) elimination (see
  `models._kernels.exit_solver`) that keeps every component to a few D machine epsilons
  relative, even when h is far below 1e-50.

Where the accident cannot be reached, h = 0 and g = +inf, and `accident_reachable` says so.
Values below the float64 range (about 1e-308) flush to zero; reachability is decided from the
structure of the chain, not from the numbers, so such an h is never mistaken for "unreachable".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models._kernels import exit_solver
from models.chain import RiskChain
from models.errors import InvalidParameterError


@dataclass(frozen=True, slots=True)
class ExitAnalysis:
    """Exit quantities per state 0..D+2 (crash D+1 and terminal D+2 last).

    Times are in frames; the `*_s` properties convert with the frame period.
    """

    frame_period_s: float
    exit_probability: NDArray[np.float64]
    """h(x) = P_x(accident before the trip ends)."""
    safe_probability: NDArray[np.float64]
    """P_x(the trip ends before an accident), computed directly, not as 1 - h."""
    expected_trip_frames: NDArray[np.float64]
    """t(x) = E_x[min(T_accident, T_terminal)]; 0 at the crash and terminal states."""
    expected_exit_time_frames: NDArray[np.float64]
    """g(x) = E_x[T_accident] over a sequence of trips (docs/model.md, section 5); +inf where
    unreachable."""
    expected_accident_trip_frames: NDArray[np.float64]
    """E_x[T_accident | T_accident < T_terminal]; NaN where h(x) = 0."""
    expected_visits: NDArray[np.float64]
    """Expected visits to each state per trip from state 0 (row 0 of the fundamental matrix);
    the crash entry is h(0), the terminal entry 1 - h(0)."""
    accident_reachable: NDArray[np.bool_]
    """Whether the crash state can be reached from each state with positive probability."""
    trip_terminates: NDArray[np.bool_]
    """Whether from each state the trip ends (at T or in a crash) with probability 1."""

    @property
    def h0(self) -> float:
        """h(0): probability that a trip from free driving ends in an accident."""
        return float(self.exit_probability[0])

    @property
    def g0_frames(self) -> float:
        """g(0) in frames."""
        return float(self.expected_exit_time_frames[0])

    @property
    def g0_s(self) -> float:
        """g(0) in seconds."""
        return self.g0_frames * self.frame_period_s

    @property
    def expected_exit_time_s(self) -> NDArray[np.float64]:
        """g(x) in seconds."""
        return self.expected_exit_time_frames * self.frame_period_s

    @property
    def expected_trip_s(self) -> float:
        """Expected trip length from state 0, in seconds."""
        return float(self.expected_trip_frames[0]) * self.frame_period_s


def exit_analysis(chain: RiskChain) -> ExitAnalysis:
    """h, 1 - h, t, g and the occupancy of `chain` (eq. 12-15) in O(D)."""
    return birth_death_exit_analysis(
        chain.up, chain.down, frame_period_s=chain.space.frame_period_s
    )


def birth_death_exit_analysis(
    up: ArrayLike, down: ArrayLike, *, frame_period_s: float = 1.0
) -> ExitAnalysis:
    """Exit analysis of any birth-death chain on 0..D with exits 0 -> T and D -> D+1.

    `up[i]` is P(i -> i+1) (for i = D, the accident), `down[i]` is P(i -> i-1) (for i = 0, the
    terminal state); what is left of each row is the probability of staying.
    """
    up_arr = np.ascontiguousarray(up, dtype=np.float64)
    down_arr = np.ascontiguousarray(down, dtype=np.float64)
    if up_arr.ndim != 1 or up_arr.shape != down_arr.shape or up_arr.size == 0:
        raise InvalidParameterError(
            "up", up_arr.shape, f"up and down must be equal, non-empty 1-D (down {down_arr.shape})"
        )
    for name, band in (("up", up_arr), ("down", down_arr)):
        bad = np.flatnonzero(~((band >= 0.0) & (band <= 1.0)))
        if bad.size:
            i = int(bad[0])
            raise InvalidParameterError(f"{name}[{i}]", float(band[i]), "must lie in [0, 1]")
    out_of_row = np.flatnonzero(up_arr + down_arr > 1.0 + 1e-12)
    if out_of_row.size:
        i = int(out_of_row[0])
        raise InvalidParameterError(
            f"down[{i}]", float(down_arr[i]), f"up + down = {up_arr[i] + down_arr[i]!r} exceeds 1"
        )
    n = up_arr.size
    h = np.empty(n)
    safe = np.empty(n)
    trip = np.empty(n)
    trip_accident = np.empty(n)
    visits = np.empty(n)
    accident_reachable = np.empty(n, dtype=np.bool_)
    terminal_reachable = np.empty(n, dtype=np.bool_)
    exit_solver.solve_exits(
        up_arr,
        down_arr,
        h,
        safe,
        trip,
        trip_accident,
        visits,
        accident_reachable,
        terminal_reachable,
    )
    h0, safe0, trip0 = float(h[0]), float(safe[0]), float(trip[0])
    # Renewal over trips (docs/model.md, section 5): g(0) = (t(0) + 1 - h(0)) / h(0), never via
    # the singular system.
    g0 = (trip0 + safe0) / h0 if h0 > 0.0 and math.isfinite(trip0) else math.inf
    with np.errstate(invalid="ignore"):
        g = np.where(safe > 0.0, trip + safe * (1.0 + g0), trip)
        given_accident = np.where(h > 0.0, trip_accident / np.where(h > 0.0, h, 1.0), np.nan)
    terminates = np.isfinite(trip)
    return ExitAnalysis(
        frame_period_s=frame_period_s,
        exit_probability=_extend(h, crash=1.0, terminal=0.0),
        safe_probability=_extend(safe, crash=0.0, terminal=1.0),
        expected_trip_frames=_extend(trip, crash=0.0, terminal=0.0),
        expected_exit_time_frames=_extend(g, crash=0.0, terminal=1.0 + g0),
        expected_accident_trip_frames=_extend(given_accident, crash=0.0, terminal=math.nan),
        expected_visits=_extend(visits, crash=h0, terminal=safe0),
        accident_reachable=np.concatenate((accident_reachable, [True, False])),
        trip_terminates=np.concatenate((terminates, [True, True])),
    )


def exit_log_odds_from_zero(up: ArrayLike, down: ArrayLike) -> NDArray[np.float64]:
    """log((1 - h(0)) / h(0)), the log-odds of a safe end from state 0, of many birth-death
    chains at once (the last axis is the state 0..D; see `birth_death_exit_analysis` for up
    and down), by the gambler's-ruin closed form

        (1 - h(0)) / h(0) = sum_{j=0}^{D} prod_{i=0}^{j} down_i / up_i = (down_0 / up_0) S,

        S = 1 + sum_{j=1}^{D} prod_{i=1}^{j} down_i / up_i,

    in logarithms (`log_ruin_sum` for log S): a sum of non-negative terms, so, like the
    solver, it keeps its relative accuracy however small h(0) is. +inf where some up_i = 0
    (the accident is never reached), -inf where down_0 = 0 and no up_i is (the trip never
    ends). S depends on rows 1..D alone, so integrals over a posterior compute it once per
    (alpha, beta) and add row 0's log(down_0 / up_0)."""
    up_arr = np.asarray(up, dtype=np.float64)
    down_arr = np.asarray(down, dtype=np.float64)
    blocked = np.any(up_arr == 0.0, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):  # log 0 = -inf: a term that vanishes
        log_ratios = np.log(down_arr) - np.log(np.where(up_arr == 0.0, 1.0, up_arr))
        log_odds = log_ratios[..., 0] + log_ruin_sum(log_ratios[..., 1:])
    result: NDArray[np.float64] = np.where(blocked, np.inf, log_odds)
    return result


def log_ruin_sum(log_ratios: ArrayLike) -> NDArray[np.float64]:
    """log S, S = 1 + sum_{j=1}^{n} prod_{i=1}^{j} r_i, from log r_i = log(down_i / up_i) on
    the last axis: the gambler's-ruin sum of `exit_log_odds_from_zero` over rows 1..D, for
    callers that have the log-ratios without the bands (`models.chain.chain_log_ratios`).
    log r_i = +inf (up_i = 0: the row is never left upward) makes S infinite, whatever
    follows; -inf (down_i = 0) ends the products.

    Log-sum-exp by hand, the largest term (at least the leading 1) factored out so that the
    rest are exponentials in (0, 1]; scipy's costs more than the sum on the short axis. The
    sums run over the state axis moved to the front (contiguous), so that each step is one
    vector operation over all the chains (`chain_log_ratios` returns that layout already)."""
    ratios = np.ascontiguousarray(np.moveaxis(np.asarray(log_ratios, dtype=np.float64), -1, 0))
    with np.errstate(invalid="ignore"):  # inf - inf: only where S is infinite anyway
        if ratios.shape[0] > 0 and ratios.shape[0] * 64 <= ratios.size:
            # Many chains: the running sum state by state, each step one vector addition
            # (numpy's cumsum along a short axis pays a call per chain); the same additions
            # in the same order as cumsum's.
            partial = np.empty_like(ratios)
            partial[0] = ratios[0]
            for i in range(1, ratios.shape[0]):
                np.add(partial[i - 1], ratios[i], out=partial[i])
        else:
            partial = np.cumsum(ratios, axis=0)
        largest = np.maximum(partial.max(axis=0, initial=0.0), 0.0)
        total = largest + np.log(np.exp(-largest) + np.exp(partial - largest).sum(axis=0))
    log_s: NDArray[np.float64] = np.where(np.isnan(total), np.inf, total)
    return log_s


def exit_probabilities_from_zero(up: ArrayLike, down: ArrayLike) -> NDArray[np.float64]:
    """h(0) of many birth-death chains at once: 1 / (1 + exp(`exit_log_odds_from_zero`)),
    as exp(-log(1 + e^x)) so that it keeps its relative accuracy at any size. A chain with
    some up_i = 0 never reaches the accident (h(0) = 0); one with down_0 = 0 never ends its
    trip (h(0) = 1). For integrating h(0) over a posterior, where one solve per point would
    cost a Python loop."""
    h0: NDArray[np.float64] = np.exp(-np.logaddexp(0.0, exit_log_odds_from_zero(up, down)))
    return h0


def _extend(values: NDArray[np.float64], *, crash: float, terminal: float) -> NDArray[np.float64]:
    extended = np.concatenate((values, [crash, terminal]))
    extended.flags.writeable = False
    return extended
