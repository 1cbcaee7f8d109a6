"""The exit solver: h, 1 - h, the trip length and the visits of a birth-death chain
(docs/model.md, section 5).

A subtraction-free O(n) elimination in the spirit of GTH: every pivot is a sum of products of
non-negative numbers (never 1 - P_ii), so each output keeps a relative error of a few n machine
epsilons however small it is. `models.exit` builds the exit analysis from it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numba
import numpy as np
from numpy.typing import NDArray


def _solve_exits_py(
    up: NDArray[np.float64],
    down: NDArray[np.float64],
    h: NDArray[np.float64],
    safe: NDArray[np.float64],
    trip: NDArray[np.float64],
    trip_accident: NDArray[np.float64],
    visits: NDArray[np.float64],
    accident_reachable: NDArray[np.bool_],
    terminal_reachable: NDArray[np.bool_],
) -> None:
    """Exit quantities of a birth-death chain on 0..n-1 with exits at both ends (eq. 12-15).

    From state i the chain moves to i+1 with probability up[i] and to i-1 with down[i] (the
    rest is staying); up[n-1] enters the accident state, down[0] the terminal state. Outputs,
    per state: h (accident before terminal), safe (terminal before accident, computed as such
    rather than as 1 - h), trip (expected steps to either exit), trip_accident (E[steps;
    accident]), visits (expected visits when starting from state 0) and structural
    reachability of each exit.

    Every quantity is built from sums and products of non-negative numbers only, so each has a
    relative error of a few n machine epsilons however small it is. The top-down sweep computes,
    for the region {i..n-1}: a = P_i(accident before stepping below i), b = P_i(step below i
    first), tau = E_i[steps until either], with the pivot z = down[i] + up[i] a[i+1], the
    probability that a visit to i is its last one (GTH-style: never 1 - P_ii). The bottom-up
    sweep then composes h(i) = a(i) + b(i) h(i-1) and its relatives.
    """
    n = up.shape[0]
    a = np.empty(n + 1)
    b = np.empty(n)
    pivot = np.empty(n)
    tau = np.empty(n + 1)
    a[n] = 1.0
    tau[n] = 0.0
    for i in range(n - 1, -1, -1):
        z = down[i] + up[i] * a[i + 1]
        pivot[i] = z
        if z > 0.0:
            a[i] = up[i] * a[i + 1] / z
            b[i] = down[i] / z
            tau[i] = (1.0 + (up[i] * tau[i + 1] if up[i] > 0.0 else 0.0)) / z
        else:  # absorbing trap: i is never left
            a[i] = 0.0
            b[i] = 0.0
            tau[i] = math.inf
    h_below = 0.0
    safe_below = 1.0
    trip_below = 0.0
    for i in range(n):
        h_i = a[i] + b[i] * h_below
        h[i] = min(h_i, 1.0)
        safe[i] = min(b[i] * safe_below, 1.0)
        trip[i] = tau[i] + (b[i] * trip_below if b[i] > 0.0 else 0.0)
        h_below = h_i
        safe_below = safe[i]
        trip_below = trip[i]
    # E[steps; accident] is the expected trip length with reward h(i) per visit to i.
    rho = np.empty(n + 1)
    rho[n] = 0.0
    for i in range(n - 1, -1, -1):
        if pivot[i] > 0.0:
            rho[i] = (h[i] + (up[i] * rho[i + 1] if up[i] > 0.0 else 0.0)) / pivot[i]
        else:
            rho[i] = 0.0 if h[i] == 0.0 else math.inf
    below = 0.0
    for i in range(n):
        trip_accident[i] = rho[i] + (b[i] * below if b[i] > 0.0 else 0.0)
        below = trip_accident[i]
    # Visits from state 0: P_0(reach j) / P_j(no return), with e(j) = P_j(terminal before j+1).
    reach = 1.0
    e_below = 1.0
    for j in range(n):
        escape = up[j] * a[j + 1] + down[j] * e_below
        if reach == 0.0:
            visits[j] = 0.0
        elif escape > 0.0:
            visits[j] = reach / escape
        else:
            visits[j] = math.inf
        z = up[j] + down[j] * e_below
        if z > 0.0:
            reach = reach * (up[j] / z)
            e_below = down[j] * e_below / z
        else:
            reach = 0.0
            e_below = 0.0
    reachable = True
    for i in range(n - 1, -1, -1):
        reachable = reachable and up[i] > 0.0
        accident_reachable[i] = reachable
    reachable = True
    for i in range(n):
        reachable = reachable and down[i] > 0.0
        terminal_reachable[i] = reachable


solve_exits = cast(Callable[..., None], numba.njit(cache=True, nogil=True)(_solve_exits_py))
