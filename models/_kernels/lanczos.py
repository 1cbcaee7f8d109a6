"""Lanczos on a discrete measure: the Jacobi matrix of its orthogonal polynomials
(docs/model.md, section 10).

Compiled because the rules a quote needs are many and mostly small (a few dozen points, six to
twelve nodes), where a vectorised step costs its dispatch rather than its arithmetic, and a
BLAS call on the larger ones wakes OpenBLAS's threads for more than the work.
`models.quadrature` builds its Gauss rules from it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numba
import numpy as np
from numpy.typing import NDArray


def _lanczos_py(
    x: NDArray[np.float64],
    w: NDArray[np.float64],
    breakdown: float,
    diagonal: NDArray[np.float64],
    off: NDArray[np.float64],
) -> int:
    """Fill `diagonal` (n nodes) and `off` (n - 1) with the Jacobi matrix of the measure
    sum_i w_i delta(x_i), normalised: Lanczos on diag(x) from sqrt(w / sum w), each new
    vector reorthogonalised against all before it by classical Gram-Schmidt, twice. Returns
    how many nodes the matrix has: fewer than asked where the recurrence breaks down (a next
    off-diagonal at most `breakdown`), the measure having no more orthogonal polynomials."""
    nodes: int = diagonal.shape[0]
    points = x.shape[0]
    basis = np.zeros((nodes, points))
    vector = np.empty(points)
    coefficients = np.empty(nodes)
    total = 0.0
    for p in range(points):
        total += w[p]
    for p in range(points):
        basis[0, p] = math.sqrt(w[p] / total)
    for k in range(nodes):
        product = 0.0
        for p in range(points):
            vector[p] = x[p] * basis[k, p]
            product += vector[p] * basis[k, p]
        diagonal[k] = product
        if k == nodes - 1:
            break
        for _ in range(2):
            for j in range(k + 1):
                product = 0.0
                for p in range(points):
                    product += basis[j, p] * vector[p]
                coefficients[j] = product
            for j in range(k + 1):
                for p in range(points):
                    vector[p] -= coefficients[j] * basis[j, p]
        norm = 0.0
        for p in range(points):
            norm += vector[p] * vector[p]
        norm = math.sqrt(norm)
        if not norm > breakdown:
            return k + 1
        off[k] = norm
        for p in range(points):
            basis[k + 1, p] = vector[p] / norm
    return nodes


lanczos = cast(Callable[..., int], numba.njit(cache=True, nogil=True)(_lanczos_py))
