"""Tests of models/trip_records.py: a suspended trip's record resumes only under its own space."""

from __future__ import annotations

import numpy as np
import pytest

from models import StateSpace, Telemetry, count_trip
from models.trip_counter import TripCounter
from tests.models.test_trip_counter import SPACE


def test_resume_refuses_records_of_another_space_or_malformed_before_opening_any() -> None:
    other = TripCounter(StateSpace.from_config(n_intervals=4))
    (foreign,) = other.suspend([other.open()])
    counter = TripCounter(SPACE)
    (good,) = counter.suspend([counter.open()])
    for bad in (foreign, good[:-8], good + b"\0" * 8, good[:-1], b""):
        with pytest.raises(ValueError, match="records"):
            counter.resume([good, bad])
        assert counter.n_open == 0


@pytest.mark.parametrize(
    "other",
    [
        {"frame_period_s": 0.05},
        {"detect_s": 2.2, "n_intervals": 8},
        {"deadline_s": 0.6, "n_intervals": 8},
        {"conflict_state": 3},
    ],
)
def test_resume_refuses_a_record_of_another_space_with_as_many_states(
    other: dict[str, float],
) -> None:
    foreign_space = StateSpace.from_config(**other)  # type: ignore[arg-type]
    assert foreign_space.n_states == SPACE.n_states
    assert foreign_space != SPACE
    other_counter = TripCounter(foreign_space)
    (foreign,) = other_counter.suspend([other_counter.open()])
    counter = TripCounter(SPACE)
    with pytest.raises(ValueError, match="records"):
        counter.resume([foreign])
    assert counter.n_open == 0


def test_resume_takes_a_record_of_an_equal_space_built_apart() -> None:
    """Settings given as ints make the same space as the same floats."""
    floats = StateSpace(
        frame_period_s=1.0, detect_s=10.0, deadline_s=2.0, n_intervals=4, conflict_state=2
    )
    ints = StateSpace(frame_period_s=1, detect_s=10, deadline_s=2, n_intervals=4, conflict_state=2)
    assert floats == ints
    first = TripCounter(floats)
    trip = first.open()
    first.add(Telemetry.from_columns([0.0, 1.0], ttc_s=[5.0, np.nan]), [trip, trip])
    (record,) = first.suspend([trip])
    second = TripCounter(ints)
    (again,) = second.resume([record])
    got = second.finish(int(again))
    assert (
        got.counts
        == count_trip(Telemetry.from_columns([0.0, 1.0], ttc_s=[5.0, np.nan]), floats).counts
    )
