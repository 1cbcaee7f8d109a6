"""Claim rows for a calibration (docs/model.md, section 11): each column read and checked, and
the rows a calibration can fit split from those it must leave out.

A claim row is one vehicle's period: its exposure in trips, its claim count and the per-trip
accident probability h0 the quotes used for it. A value out of its domain is an
InvalidParameterError naming its column and row (`claim_count[3]`).
"""

from __future__ import annotations

import reprlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.errors import InvalidParameterError

ExclusionReason = Literal["no_exposure", "h0_zero"]
"""Why a claim row is left out of a calibration: no trips (and no claims), or h0 = 0 (no error
ever observed and no prior: the chain expects no accident, so the row says nothing of kappa)."""


@dataclass(frozen=True, slots=True)
class RowSplit:
    """Claim rows split into those a calibration fits and those it leaves out, with why."""

    kept: NDArray[np.int64]
    """Indices of the rows to fit, ascending."""
    excluded: NDArray[np.int64]
    """Indices of the rows left out, ascending."""
    reasons: tuple[ExclusionReason, ...]
    """Why each excluded row is left out, aligned with `excluded`; a row with neither trips nor
    h0 is `no_exposure`."""
    excluded_claims: int
    """Claims in the excluded rows (they sit in rows whose h0 is 0): claims the calibration
    cannot see, which an actuary wants to know about."""


def split_claim_rows(exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike) -> RowSplit:
    """Which rows a calibration can fit (docs/model.md, section 11): rows with h0 = 0 are left out
    (`h0_zero`), and so are rows without trips and without claims (`no_exposure`), which carry no
    information. Everything else is checked as the fits check it; trips 0 with claims > 0 is an
    InvalidParameterError naming the row."""
    exposure, counts, h = claim_columns(exposure_trips, claim_count, h0, excludable=True)
    no_exposure = exposure == 0.0
    excluded_mask = no_exposure | (h == 0.0)
    excluded = np.flatnonzero(excluded_mask)
    reasons: tuple[ExclusionReason, ...] = tuple(
        "no_exposure" if no_exposure[i] else "h0_zero" for i in excluded
    )
    return RowSplit(
        kept=np.flatnonzero(~excluded_mask),
        excluded=excluded,
        reasons=reasons,
        excluded_claims=int(counts[excluded].sum()),
    )


def claim_columns(
    exposure_trips: ArrayLike, claim_count: ArrayLike, h0: ArrayLike, *, excludable: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    """The three columns of claim rows as float64, int64, float64, each value in its domain:
    trips finite and > 0, counts whole and >= 0, h0 in (0, 1]. With `excludable`, trips 0
    (without claims) and h0 = 0 pass too, for `split_claim_rows` to sort out."""
    exposure = float_column("exposure_trips", exposure_trips)
    n = exposure.size
    counts = count_column("claim_count", claim_count, n)
    h = float_column("h0", h0, n)
    bad = np.flatnonzero(exposure < 0.0)
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"exposure_trips[{i}]", float(exposure[i]), "must be >= 0")
    bad = np.flatnonzero((exposure == 0.0) & (counts > 0))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(
            f"exposure_trips[{i}]", 0.0, f"no trips cannot have {int(counts[i])} claims"
        )
    bad = np.flatnonzero(~((h >= 0.0) & (h <= 1.0)))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"h0[{i}]", float(h[i]), "must lie in [0, 1]")
    if not excludable:
        for name, column in (("exposure_trips", exposure), ("h0", h)):
            bad = np.flatnonzero(column == 0.0)
            if bad.size:
                i = int(bad[0])
                raise InvalidParameterError(
                    f"{name}[{i}]", 0.0, "must be > 0: leave the row out (split_claim_rows)"
                )
    return exposure, counts, h


def float_column(name: str, values: ArrayLike, n: int | None = None) -> NDArray[np.float64]:
    """A column of finite numbers as float64: one per row, `n` rows (or at least one)."""
    try:
        column = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidParameterError(name, reprlib.repr(values), "must be numbers") from exc
    _check_shape(name, column, n)
    bad = np.flatnonzero(~np.isfinite(column))
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"{name}[{i}]", float(column[i]), "must be a finite number")
    return column


def count_column(name: str, values: ArrayLike, n: int | None) -> NDArray[np.int64]:
    """A column of whole numbers >= 0 as int64: one per row, `n` rows (or at least one)."""
    raw = np.asarray(values)
    if raw.dtype.kind not in "iuf":
        raise InvalidParameterError(name, raw.dtype.name, "must be whole numbers")
    _check_shape(name, raw, n)
    as_float = raw.astype(np.float64)
    bad = np.flatnonzero(
        ~(np.isfinite(as_float) & (as_float >= 0) & (as_float == np.floor(as_float)))
    )
    if bad.size:
        i = int(bad[0])
        raise InvalidParameterError(f"{name}[{i}]", raw[i].item(), "must be a whole number >= 0")
    return raw.astype(np.int64)


def _check_shape(name: str, column: NDArray[np.generic], n: int | None) -> None:
    if column.ndim != 1:
        raise InvalidParameterError(name, column.shape, "must be one value per row (1-D)")
    if n is None:
        if column.size == 0:
            raise InvalidParameterError(name, column.shape, "needs at least one row")
    elif column.size != n:
        raise InvalidParameterError(
            name, column.size, f"must have one value per row: there are {n} rows"
        )


def vehicle_index(
    vehicle: ArrayLike, n: int | None
) -> tuple[NDArray[np.generic], NDArray[np.int64]]:
    """The distinct vehicle ids, sorted, and each row's position among them."""
    ids = np.asarray(vehicle)
    _check_shape("vehicle", ids, n)
    if ids.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(ids))
        if bad.size:
            i = int(bad[0])
            raise InvalidParameterError(f"vehicle[{i}]", float(ids[i]), "must be an id, not NaN")
    try:
        unique, inverse = np.unique(ids, return_inverse=True)
    except TypeError as exc:
        raise InvalidParameterError("vehicle", ids.dtype.name, "ids must be comparable") from exc
    return unique, inverse.astype(np.int64)


def sum_by(index: NDArray[np.int64], values: NDArray[np.float64], n: int) -> NDArray[np.float64]:
    """The sum of `values` over the rows of each index 0..n-1."""
    sums = np.bincount(index, weights=values, minlength=n)
    return sums.astype(np.float64, copy=False)
