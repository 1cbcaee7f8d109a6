"""Path simulation: Monte Carlo trips of the birth-death chain from free driving.

`models.simulate` calls it and grows the output buffer while the kernel reports it too small.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import cast

import numba
import numpy as np
from numpy.typing import NDArray


def _simulate_paths_py(
    up: NDArray[np.float64],
    down: NDArray[np.float64],
    n_paths: int,
    seed: int,
    max_steps: int,
    states: NDArray[np.int64],
    offsets: NDArray[np.int64],
) -> int:
    """Paths of the birth-death chain from state 0 until the accident (n) or terminal (n+1).

    Writes the states of all paths into `states` back to back (each path starts with 0 and ends
    with its exit state, or is cut after `max_steps` steps) and their starts into `offsets`;
    returns the number of states written, or -1 if `states` is too small.
    """
    # numba's own Mersenne Twister, seeded per call: the legacy API is what it compiles.
    np.random.seed(seed)  # noqa: NPY002
    n = up.shape[0]
    accident = n
    terminal = n + 1
    position = 0
    for path in range(n_paths):
        offsets[path] = position
        state = 0
        if position >= states.shape[0]:
            return -1
        states[position] = 0
        position += 1
        for _ in range(max_steps):
            u = np.random.random()  # noqa: NPY002
            if u < up[state]:
                state = state + 1
            elif u < up[state] + down[state]:
                state = state - 1 if state > 0 else terminal
            if position >= states.shape[0]:
                return -1
            states[position] = state
            position += 1
            if state in (accident, terminal):
                break
    offsets[n_paths] = position
    return position


simulate_paths = cast(Callable[..., int], numba.njit(cache=True, nogil=True)(_simulate_paths_py))
