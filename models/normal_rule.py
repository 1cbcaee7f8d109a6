"""Gauss-Hermite rules for expectations over standard normals: E[f(Z)] ~ sum_k w_k f(z_k),
the weights summing to 1 (numpy's probabilists' nodes, `hermegauss`). A quote's logistic p0
(two normals), a driver's trip law (`models.trip_effect`) and the check fleets' truth over
varying trips integrate with them. Cached per size and read-only."""

from __future__ import annotations

import functools

import numpy as np
from numpy.polynomial import hermite_e
from numpy.typing import NDArray


@functools.cache
def standard_normal_rule(nodes: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Nodes and weights for E[f(Z)], Z ~ N(0, 1)."""
    z, w = hermite_e.hermegauss(nodes)
    w = w / w.sum()
    z.flags.writeable = False
    w.flags.writeable = False
    return z, w


@functools.cache
def standard_normal_rule_2d(nodes: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The tensor rule for E[f(Z)], Z ~ N(0, I_2): points (n^2, 2) and their weights."""
    z, w = standard_normal_rule(nodes)
    points = np.column_stack((np.repeat(z, nodes), np.tile(z, nodes)))
    weights = np.multiply.outer(w, w).ravel()
    points.flags.writeable = False
    weights.flags.writeable = False
    return points, weights
