"""Claim rows (docs/model.md, section 11): the rows a calibration leaves out, and bad values
refused by column and row.
"""

from __future__ import annotations

import math

import pytest

from models import (
    InvalidParameterError,
    calibrate,
    split_claim_rows,
)

# --- rows in and out --------------------------------------------------------------------------


def test_rows_without_h0_or_trips_are_split_off_with_the_reason() -> None:
    trips = [1000.0, 0.0, 800.0, 500.0, 0.0]
    claims = [1, 0, 2, 0, 0]
    h0 = [1e-3, 1e-3, 0.0, 2e-3, 0.0]
    split = split_claim_rows(trips, claims, h0)
    assert split.kept.tolist() == [0, 3]
    assert split.excluded.tolist() == [1, 2, 4]
    assert split.reasons == ("no_exposure", "h0_zero", "no_exposure")
    assert split.excluded_claims == 2
    with pytest.raises(InvalidParameterError, match="no trips cannot have 3 claims") as caught:
        split_claim_rows([1000.0, 0.0], [0, 3], [1e-3, 1e-3])
    assert caught.value.field == "exposure_trips[1]"


VEHICLE = [1, 1, 2, 3, 4, 5]
TRIPS = [1000.0, 1200.0, 800.0, 900.0, 1500.0, 700.0]
CLAIMS = [1, 0, 2, 1, 3, 0]
H0 = [1e-3, 1e-3, 2e-3, 1.5e-3, 3e-3, 0.5e-3]


def replaced(column: list[float] | list[int], index: int, value: float) -> list[float]:
    values = [float(v) for v in column]
    values[index] = value
    return values


@pytest.mark.parametrize(
    ("arguments", "field"),
    [
        ((VEHICLE, TRIPS, replaced(CLAIMS, 3, -1), H0), "claim_count[3]"),
        ((VEHICLE, TRIPS, replaced(CLAIMS, 3, 1.5), H0), "claim_count[3]"),
        ((VEHICLE, TRIPS, replaced(CLAIMS, 0, math.nan), H0), "claim_count[0]"),
        ((VEHICLE, replaced(TRIPS, 2, 0.0), CLAIMS, H0), "exposure_trips[2]"),
        ((VEHICLE, replaced(TRIPS, 1, 0.0), CLAIMS, H0), "exposure_trips[1]"),
        ((VEHICLE, replaced(TRIPS, 1, -5.0), CLAIMS, H0), "exposure_trips[1]"),
        ((VEHICLE, replaced(TRIPS, 4, math.nan), CLAIMS, H0), "exposure_trips[4]"),
        ((VEHICLE, TRIPS, CLAIMS, replaced(H0, 5, math.nan)), "h0[5]"),
        ((VEHICLE, TRIPS, CLAIMS, replaced(H0, 5, 0.0)), "h0[5]"),
        ((VEHICLE, TRIPS, CLAIMS, replaced(H0, 2, 1.5)), "h0[2]"),
        ((VEHICLE, TRIPS, CLAIMS[:-1], H0), "claim_count"),
        ((VEHICLE, TRIPS, CLAIMS, H0[:-1]), "h0"),
        ((VEHICLE[:-1], TRIPS, CLAIMS, H0), "vehicle"),
        (([1.0, 1.0, 2.0, math.nan, 4.0, 5.0], TRIPS, CLAIMS, H0), "vehicle[3]"),
        ((VEHICLE, [], [], []), "exposure_trips"),
    ],
)
def test_bad_rows_are_refused_by_name(
    arguments: tuple[list[float], list[float], list[float], list[float]], field: str
) -> None:
    with pytest.raises(InvalidParameterError) as caught:
        calibrate(*arguments, folds=2)
    assert caught.value.field == field
