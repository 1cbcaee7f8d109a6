"""Tests of models/telemetry.py: frames and their time-to-collision (eq. 1, docs/model.md, section
1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from models.counting import count_trip, count_trips
from models.errors import InvalidTelemetryError
from models.states import StateSpace
from models.telemetry import Telemetry, time_to_accident, time_to_collision

NAN = math.nan
INF = math.inf


def _ttc(
    *,
    x_follow_m: float = 0.0,
    v_follow_mps: float,
    x_lead_m: float,
    v_lead_mps: float,
    length_m: float = 0.0,
) -> float:
    """TTC of a single frame given by positions."""
    result = time_to_collision(
        x_follow_m=[x_follow_m],
        v_follow_mps=[v_follow_mps],
        x_lead_m=[x_lead_m],
        v_lead_mps=[v_lead_mps],
        length_m=[length_m],
    )
    assert result.shape == (1,)
    return float(result[0])


def _gap_ttc(gap_m: float, v_follow_mps: float, v_lead_mps: float) -> float:
    result = time_to_collision(gap_m=[gap_m], v_follow_mps=[v_follow_mps], v_lead_mps=[v_lead_mps])
    return float(result[0])


# ---------------------------------------------------------------------------------------------
# time_to_collision (eq. 1)
# ---------------------------------------------------------------------------------------------


def test_gap_is_lead_minus_follow_minus_length() -> None:
    # gap = 50 - 0 - 5 = 45 m, closing 20 - 10 = 10 m/s: 4.5 s.
    assert (
        _ttc(x_follow_m=0.0, v_follow_mps=20.0, x_lead_m=50.0, v_lead_mps=10.0, length_m=5.0) == 4.5
    )
    # gap = 130 - 100 - 4 = 26 m, closing 13 m/s: 2 s (all exact in binary).
    assert (
        _ttc(x_follow_m=100.0, v_follow_mps=25.0, x_lead_m=130.0, v_lead_mps=12.0, length_m=4.0)
        == 2.0
    )


def test_ttc_is_gap_over_closing_speed() -> None:
    assert _gap_ttc(30.0, 25.0, 10.0) == 2.0
    assert _gap_ttc(7.0, 5.0, 0.0) == 1.4  # approaching a stopped leader
    assert _gap_ttc(1.0, 3.0, 0.5) == 0.4


@pytest.mark.parametrize(
    ("v_follow_mps", "v_lead_mps"),
    [(10.0, 20.0), (15.0, 15.0), (0.0, 0.0), (0.0, 3.0)],
    ids=["receding", "same-speed", "both-stopped", "follower-stopped"],
)
def test_not_approaching_is_infinite(v_follow_mps: float, v_lead_mps: float) -> None:
    assert _gap_ttc(20.0, v_follow_mps, v_lead_mps) == INF
    assert (
        _ttc(v_follow_mps=v_follow_mps, x_lead_m=25.0, v_lead_mps=v_lead_mps, length_m=5.0) == INF
    )


@pytest.mark.parametrize("closing_mps", [5e-324, 1e-310, 2.2250738585072014e-308])
def test_tiny_closing_speed_is_a_huge_ttc_without_a_warning(closing_mps: float) -> None:
    # 10 m / closing exceeds the largest float: the TTC is +inf (state 0). Inputs are valid
    # (finite, >= 0), so no floating-point warning may escape (the suite runs with -W error).
    assert _gap_ttc(10.0, closing_mps, 0.0) == INF
    assert _ttc(v_follow_mps=closing_mps, x_lead_m=10.0, v_lead_mps=0.0) == INF


def test_no_leader_is_infinite() -> None:
    ttc = time_to_collision(
        x_follow_m=[0.0, 0.0],
        v_follow_mps=[30.0, 30.0],
        x_lead_m=[NAN, NAN],
        v_lead_mps=[NAN, NAN],
        length_m=[NAN, 4.5],
    )
    assert ttc.tolist() == [INF, INF]
    assert _gap_ttc(NAN, 30.0, NAN) == INF


@pytest.mark.parametrize(
    ("gap_m", "v_follow_mps", "v_lead_mps"),
    [(0.0, 10.0, 5.0), (-1.0, 10.0, 5.0), (0.0, 5.0, 10.0), (-0.5, 0.0, 0.0), (0.0, 7.0, 7.0)],
)
def test_contact_is_zero_whatever_the_speeds(
    gap_m: float, v_follow_mps: float, v_lead_mps: float
) -> None:
    assert _gap_ttc(gap_m, v_follow_mps, v_lead_mps) == 0.0
    # Overlapping positions: 10 - 0 - 10.5 = -0.5 m.
    overlap = _ttc(
        v_follow_mps=v_follow_mps, x_lead_m=10.0 + gap_m, v_lead_mps=v_lead_mps, length_m=10.0
    )
    assert overlap == 0.0


def test_contact_is_the_crash_state() -> None:
    space = StateSpace.from_config()
    ttc = _gap_ttc(-0.2, 3.0, 3.0)
    assert int(space.state_of_ttc(ttc)) == space.crash_state


def test_vectorised_over_frames() -> None:
    x_follow = np.array([0.0, 10.0, 20.0, 30.0, 40.0])
    v_follow = np.array([20.0, 20.0, 10.0, 0.0, 20.0])
    x_lead = np.array([50.0, 40.0, NAN, 30.5, 41.0])
    v_lead = np.array([10.0, 25.0, NAN, 0.0, 18.0])
    length = np.array([5.0, 5.0, NAN, 4.0, 1.0])
    ttc = time_to_collision(
        x_follow_m=x_follow,
        v_follow_mps=v_follow,
        x_lead_m=x_lead,
        v_lead_mps=v_lead,
        length_m=length,
    )
    # 45/10, receding, no leader, contact (gap -3.5), gap 0 -> contact.
    assert ttc.tolist() == [4.5, INF, INF, 0.0, 0.0]


def test_gap_source_and_positions_agree() -> None:
    rng = np.random.default_rng(7)
    n = 200
    x_follow = rng.uniform(-500.0, 500.0, n)
    length = rng.uniform(0.0, 6.0, n)
    x_lead = x_follow + length + rng.uniform(-2.0, 60.0, n)
    v_follow = rng.uniform(0.0, 40.0, n)
    v_lead = rng.uniform(0.0, 40.0, n)
    by_positions = time_to_collision(
        x_follow_m=x_follow,
        v_follow_mps=v_follow,
        x_lead_m=x_lead,
        v_lead_mps=v_lead,
        length_m=length,
    )
    gap = x_lead - x_follow - length
    by_gap = time_to_collision(gap_m=gap, v_follow_mps=v_follow, v_lead_mps=v_lead)
    np.testing.assert_array_equal(by_positions, by_gap)  # same float gap, same division
    closing = v_follow - v_lead
    expected = [
        0.0 if g <= 0 else (g / c if c > 0 else INF) for g, c in zip(gap, closing, strict=True)
    ]
    np.testing.assert_array_equal(by_gap, expected)


def test_time_to_accident_is_minus_ttc() -> None:
    assert time_to_accident([2.0, 0.0, INF]).tolist() == [-2.0, -0.0, -INF]
    assert all(v <= 0.0 for v in time_to_accident([0.1, 5.0]))


def test_time_to_collision_needs_a_gap_and_both_speeds() -> None:
    with pytest.raises(InvalidTelemetryError) as info:
        time_to_collision(x_follow_m=[0.0], v_follow_mps=[1.0], v_lead_mps=[1.0], length_m=[1.0])
    assert info.value.field in {"gap_m", "x_lead_m"}
    with pytest.raises(InvalidTelemetryError) as info:
        time_to_collision(gap_m=[10.0], v_follow_mps=[1.0])
    assert info.value.field == "v_lead_mps"
    with pytest.raises(InvalidTelemetryError) as info:
        time_to_collision(gap_m=[10.0], v_lead_mps=[1.0])
    assert info.value.field in {"v_follow_mps", "v_lead_mps"}


# ---------------------------------------------------------------------------------------------
# The three sources through the counting pass (the TTC the model actually uses)
# ---------------------------------------------------------------------------------------------


def _frame_ttcs(telemetry: Telemetry) -> list[float]:
    """TTC of each frame as the counting pass sees it: one-frame trips report their min TTC."""
    space = StateSpace.from_config()
    trips = count_trips(telemetry, np.arange(telemetry.n_frames + 1), space)
    return [trip.min_ttc_s for trip in trips]


def test_gap_source_through_the_counting_pass() -> None:
    telemetry = Telemetry.from_columns(
        [0.0, 1.0, 2.0, 3.0],
        gap_m=[30.0, NAN, -1.0, 10.0],
        v_follow_mps=[25.0, 20.0, 3.0, 5.0],
        v_lead_mps=[10.0, NAN, 4.0, 6.0],
    )
    assert _frame_ttcs(telemetry) == [2.0, INF, 0.0, INF]


def test_positions_source_through_the_counting_pass() -> None:
    telemetry = Telemetry.from_columns(
        [0.0, 1.0, 2.0],
        x_follow_m=[0.0, 0.0, 0.0],
        v_follow_mps=[20.0, 20.0, 0.0],
        x_lead_m=[50.0, NAN, 4.0],
        v_lead_mps=[10.0, NAN, 0.0],
        length_m=[5.0, NAN, 4.5],
    )
    assert _frame_ttcs(telemetry) == [4.5, INF, 0.0]


def test_ttc_source_is_taken_as_is_and_nan_is_not_approaching() -> None:
    values = [2.0, NAN, 0.0, 1.4, 0.123456789, 1e9]
    telemetry = Telemetry.from_columns(np.arange(6.0), ttc_s=values)
    assert _frame_ttcs(telemetry) == [2.0, INF, 0.0, 1.4, 0.123456789, 1e9]
    space = StateSpace.from_config()
    summary = count_trip(telemetry, space)
    # 2.0 -> 2, NaN -> 0, 0 -> crash, 1.4 -> 5, 0.12 -> crash, 1e9 -> 0.
    expected = np.bincount([2, 0, 9, 5, 9, 0], minlength=space.n_intervals + 2)
    np.testing.assert_array_equal(summary.state_frames, expected)


# ---------------------------------------------------------------------------------------------
# Telemetry.from_columns: source selection and shape errors
# ---------------------------------------------------------------------------------------------


def _positions(n: int) -> dict[str, list[float]]:
    return {
        "x_follow_m": [0.0] * n,
        "v_follow_mps": [10.0] * n,
        "x_lead_m": [30.0] * n,
        "v_lead_mps": [5.0] * n,
        "length_m": [4.0] * n,
    }


def test_positions_source() -> None:
    telemetry = Telemetry.from_columns([0.0, 0.1, 0.2], **_positions(3))
    assert telemetry.source == "positions"
    assert telemetry.n_frames == 3
    for name in ("t_s", "x_follow_m", "v_follow_mps", "x_lead_m", "v_lead_mps", "length_m"):
        column = getattr(telemetry, name)
        assert column.dtype == np.float64
        assert column.shape == (3,)
    assert telemetry.gap_m.size == 0
    assert telemetry.ttc_s.size == 0
    np.testing.assert_array_equal(telemetry.x_lead_m, [30.0, 30.0, 30.0])


def test_gap_source() -> None:
    telemetry = Telemetry.from_columns(
        [0, 1], gap_m=[5, 6], v_follow_mps=[3.0, 3.0], v_lead_mps=[1.0, 1.0]
    )
    assert telemetry.source == "gap"
    assert telemetry.gap_m.dtype == np.float64
    np.testing.assert_array_equal(telemetry.gap_m, [5.0, 6.0])
    assert telemetry.x_lead_m.size == 0
    assert telemetry.ttc_s.size == 0


def test_ttc_source_needs_nothing_else() -> None:
    telemetry = Telemetry.from_columns([0.0, 0.1], ttc_s=[3.0, NAN])
    assert telemetry.source == "ttc"
    assert telemetry.v_follow_mps.size == 0
    np.testing.assert_array_equal(telemetry.ttc_s, [3.0, NAN])


def test_the_three_sources_have_distinct_kernel_codes() -> None:
    codes = {
        Telemetry.from_columns([0.0], **_positions(1)).source_code,
        Telemetry.from_columns(
            [0.0], gap_m=[1.0], v_follow_mps=[1.0], v_lead_mps=[1.0]
        ).source_code,
        Telemetry.from_columns([0.0], ttc_s=[1.0]).source_code,
    }
    assert len(codes) == 3


def test_no_source_is_rejected() -> None:
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0, 0.1], v_follow_mps=[1.0, 1.0], v_lead_mps=[1.0, 1.0])
    assert info.value.field in {"x_lead_m", "gap_m", "ttc_s"}
    assert info.value.index is None


@pytest.mark.parametrize(
    "extra", [{"gap_m": [1.0]}, {"ttc_s": [1.0]}], ids=["positions+gap", "positions+ttc"]
)
def test_two_sources_are_rejected(extra: dict[str, list[float]]) -> None:
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0], **_positions(1), **extra)
    assert info.value.field in {"x_lead_m", *extra}


def test_gap_and_ttc_together_are_rejected() -> None:
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns(
            [0.0], gap_m=[1.0], ttc_s=[1.0], v_follow_mps=[1.0], v_lead_mps=[1.0]
        )
    assert info.value.field in {"gap_m", "ttc_s"}


@pytest.mark.parametrize("missing", ["x_follow_m", "v_follow_mps", "v_lead_mps", "length_m"])
def test_positions_source_requires_its_columns(missing: str) -> None:
    columns = _positions(2)
    del columns[missing]
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0, 0.1], **columns)
    assert info.value.field == missing


@pytest.mark.parametrize("missing", ["v_follow_mps", "v_lead_mps"])
def test_gap_source_requires_both_speeds(missing: str) -> None:
    columns = {"gap_m": [1.0], "v_follow_mps": [1.0], "v_lead_mps": [1.0]}
    del columns[missing]
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0], **columns)
    assert info.value.field == missing


@pytest.mark.parametrize(
    "name", ["x_follow_m", "v_follow_mps", "x_lead_m", "v_lead_mps", "length_m"]
)
@pytest.mark.parametrize("length", [2, 4, 0])
def test_column_length_must_match_t(name: str, length: int) -> None:
    columns = _positions(3)
    columns[name] = [1.0] * length
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0, 0.1, 0.2], **columns)
    assert info.value.field == name
    assert info.value.index is None


@pytest.mark.parametrize("name", ["gap_m", "ttc_s"])
def test_source_column_length_must_match_t(name: str) -> None:
    columns = {name: [1.0, 2.0], "v_follow_mps": [1.0] * 3, "v_lead_mps": [1.0] * 3}
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0, 0.1, 0.2], **columns)
    assert info.value.field == name


def test_columns_must_be_one_dimensional_numbers() -> None:
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([[0.0, 0.1]], ttc_s=[1.0, 1.0])
    assert info.value.field == "t_s"
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0, 0.1], ttc_s=[[1.0, 1.0]])
    assert info.value.field == "ttc_s"
    with pytest.raises(InvalidTelemetryError) as info:
        Telemetry.from_columns([0.0], ttc_s=["fast"])
    assert info.value.field == "ttc_s"
