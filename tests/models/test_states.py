"""Tests of models/states.py: the TTA state space of eq. 6-7 (docs/model.md, section 2)."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from models.errors import InvalidParameterError, StateSpaceTooLargeError
from models.states import StateSpace

# ---------------------------------------------------------------------------------------------
# Reference: the classification of docs/model.md, section 2 in exact rational arithmetic.
#
# A setting or a TTC stands for the decimal a person wrote, i.e. the shortest repr of the float
# (TTC = 1.4 means 1.4 s, not the binary number just below it). With the settings as exact
# fractions the edges -detect + i sigma are exact, and every comparison of eq. 6 is exact.
# ---------------------------------------------------------------------------------------------


def _meant(value: float) -> Fraction:
    """The decimal meant by a finite float: its shortest round-trip form, as a fraction."""
    return Fraction(repr(float(value)))


def _exact_ttc_edges(detect_s: float, deadline_s: float, n_intervals: int) -> list[Fraction]:
    """TTC edges detect - i sigma, i = 0..D, exact (so edges[D] = deadline)."""
    detect, deadline = _meant(detect_s), _meant(deadline_s)
    sigma = (detect - deadline) / n_intervals
    return [detect - i * sigma for i in range(n_intervals + 1)]


def _reference_state(ttc_s: float, detect_s: float, deadline_s: float, n_intervals: int) -> int:
    """State of TTA = -TTC by the literal inequalities of docs/model.md, section 2, in exact
    arithmetic."""
    if ttc_s == math.inf:
        return 0  # TTA = -inf <= -detect
    tta = -_meant(ttc_s)
    detect, deadline = _meant(detect_s), _meant(deadline_s)
    sigma = (detect - deadline) / n_intervals
    if tta <= -detect:
        return 0
    if tta > -deadline:
        return n_intervals + 1
    states = [
        i
        for i in range(1, n_intervals + 1)
        if -detect + (i - 1) * sigma < tta <= -detect + i * sigma
    ]
    assert len(states) == 1, "the intervals of eq. 6 partition (-detect, -deadline]"
    return states[0]


def _default() -> StateSpace:
    return StateSpace.from_config()


# ---------------------------------------------------------------------------------------------
# Defaults (docs/model.md, section 2: the paper's experiment)
# ---------------------------------------------------------------------------------------------


def test_default_config_is_the_papers_experiment() -> None:
    space = _default()
    assert space.frame_period_s == 1.0 / 15.0
    assert space.detect_s == 2.4
    assert space.deadline_s == 0.8
    assert space.n_intervals == 8
    assert space.conflict_state == 2  # TTA = -2.0 lies in (-2.2, -2.0], state 2
    assert (space.crash_state, space.terminal_state, space.n_states) == (9, 10, 11)


def test_default_sigma_is_exactly_the_decimal_setting() -> None:
    # docs/model.md, section 2: sigma = 0.2 s by default; (2.4 - 0.8) / 8 is 0.2 in decimal, as the
    # edges are.
    assert _default().sigma_s == 0.2
    assert StateSpace.from_config(sigma_s=0.2).sigma_s == 0.2


@pytest.mark.parametrize(
    ("threshold_s", "expected_state"),
    [
        (2.0, 2),  # (-2.2, -2.0]
        (1.4, 5),  # (-1.6, -1.4]
        (2.39, 1),  # just inside (-2.4, -2.2]
        (2.2, 1),  # right-closed: -2.2 belongs to state 1
        (2.19, 2),
        (0.8, 8),  # -0.8 is the right end of state D
        (1.0, 7),
    ],
)
def test_conflict_state_from_threshold(threshold_s: float, expected_state: int) -> None:
    space = StateSpace.from_config(conflict_threshold_s=threshold_s)
    assert space.conflict_state == expected_state


@pytest.mark.parametrize("threshold_s", [2.4, 2.5, 0.79, 0.0, -1.0, math.inf, math.nan])
def test_conflict_threshold_outside_states_one_to_d_is_rejected(threshold_s: float) -> None:
    # -threshold must fall in one of the states 1..D: (-2.4, -0.8]; -2.4 itself is state 0.
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(conflict_threshold_s=threshold_s)
    assert info.value.field == "conflict_threshold_s"


# ---------------------------------------------------------------------------------------------
# sigma_s, n_intervals and their agreement
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("sigma_s", "n_intervals"),
    [(0.2, 8), (0.4, 4), (0.1, 16), (1.6, 1), (0.32, 5), (0.08, 20)],
)
def test_sigma_gives_whole_number_of_intervals(sigma_s: float, n_intervals: int) -> None:
    space = StateSpace.from_config(sigma_s=sigma_s, conflict_state=1)
    assert space.n_intervals == n_intervals
    # The edges are spaced by sigma: one rounding of a short decimal each.
    assert np.diff(space.ttc_edges_s) == pytest.approx(np.full(n_intervals, -sigma_s), rel=1e-12)


def test_sigma_within_1e9_of_whole_is_accepted() -> None:
    # 1.6 / 0.2000000000125 = 7.9999999995000..., 5e-10 from 8.
    space = StateSpace.from_config(sigma_s=0.2000000000125)
    assert space.n_intervals == 8


@pytest.mark.parametrize(
    "sigma_s",
    [
        0.20000000005,  # 1.6 / sigma = 7.999999998, 2e-9 from 8
        0.3,  # 5.33...
        0.25,  # 6.4
        2.0,  # 0.8: fewer than one interval
        3.2,  # 0.5
    ],
)
def test_sigma_not_giving_whole_number_is_rejected(sigma_s: float) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(sigma_s=sigma_s)
    assert info.value.field == "sigma_s"


@pytest.mark.parametrize("sigma_s", [0.0, -0.2, math.inf, math.nan])
def test_sigma_not_positive_finite_is_rejected(sigma_s: float) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(sigma_s=sigma_s)
    assert info.value.field == "sigma_s"


def test_n_intervals_alone_sets_sigma() -> None:
    space = StateSpace.from_config(n_intervals=4)
    assert space.n_intervals == 4
    assert space.sigma_s == pytest.approx(0.4, rel=1e-15)  # one float division of 1.6 by 4
    assert space.conflict_state == 1  # -2.0 in (-2.4, -2.0]
    assert StateSpace.from_config(n_intervals=4, conflict_threshold_s=1.4).conflict_state == 3


def test_n_intervals_and_sigma_agreeing_are_accepted() -> None:
    assert StateSpace.from_config(n_intervals=8, sigma_s=0.2) == _default()
    assert StateSpace.from_config(n_intervals=4, sigma_s=0.4).n_intervals == 4


@pytest.mark.parametrize(("n_intervals", "sigma_s"), [(4, 0.2), (8, 0.4), (9, 0.2)])
def test_n_intervals_and_sigma_disagreeing_are_rejected(n_intervals: int, sigma_s: float) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(n_intervals=n_intervals, sigma_s=sigma_s)
    assert info.value.field in {"n_intervals", "sigma_s"}


@pytest.mark.parametrize("n_intervals", [0, -1, -8])
def test_n_intervals_below_one_is_rejected(n_intervals: int) -> None:
    # docs/model.md, section 2 requires 1 <= c <= D, so D >= 1; the error must be the domain error,
    # naming D.
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(n_intervals=n_intervals)
    assert info.value.field == "n_intervals"


def test_n_intervals_below_one_is_rejected_with_conflict_state_given() -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(n_intervals=0, conflict_state=1)
    assert info.value.field == "n_intervals"


# ---------------------------------------------------------------------------------------------
# conflict_state vs conflict_threshold_s
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("state", "threshold_s"), [(2, 2.0), (5, 1.4), (1, 2.2), (8, 0.8)])
def test_conflict_state_and_threshold_agreeing_are_accepted(state: int, threshold_s: float) -> None:
    space = StateSpace.from_config(conflict_state=state, conflict_threshold_s=threshold_s)
    assert space.conflict_state == state


@pytest.mark.parametrize(("state", "threshold_s"), [(3, 2.0), (4, 1.4), (2, 2.2), (7, 0.8)])
def test_conflict_state_and_threshold_disagreeing_are_rejected(
    state: int, threshold_s: float
) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(conflict_state=state, conflict_threshold_s=threshold_s)
    assert info.value.field in {"conflict_state", "conflict_threshold_s"}


@pytest.mark.parametrize("state", [1, 4, 8])
def test_conflict_state_given_directly(state: int) -> None:
    assert StateSpace.from_config(conflict_state=state).conflict_state == state


@pytest.mark.parametrize("state", [0, 9, -1, 100])
def test_conflict_state_outside_one_to_d_is_rejected(state: int) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(conflict_state=state)
    assert info.value.field == "conflict_state"


# ---------------------------------------------------------------------------------------------
# detect > deadline > 0 and sigma > delta
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("settings", "fields"),
    [
        ({"detect_s": 0.8, "deadline_s": 0.8}, {"detect_s", "deadline_s"}),
        ({"detect_s": 0.8, "deadline_s": 2.4}, {"detect_s", "deadline_s"}),
        ({"deadline_s": 0.0}, {"deadline_s"}),
        ({"deadline_s": -0.8}, {"deadline_s"}),
        ({"deadline_s": math.nan}, {"deadline_s"}),
        ({"detect_s": 0.0}, {"detect_s"}),
        ({"detect_s": -2.4}, {"detect_s"}),
        ({"detect_s": math.inf}, {"detect_s"}),
        ({"detect_s": math.nan}, {"detect_s"}),
    ],
)
def test_detect_above_deadline_above_zero(settings: dict[str, float], fields: set[str]) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(**settings)  # type: ignore[arg-type]
    assert info.value.field in fields


@pytest.mark.parametrize(
    ("frame_period_s", "sigma_s"),
    [(0.2, 0.2), (0.25, 0.2), (0.4, 0.2), (0.1, 0.1), (0.5, 0.4)],
)
def test_sigma_must_exceed_frame_period(frame_period_s: float, sigma_s: float) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(frame_period_s=frame_period_s, sigma_s=sigma_s)
    assert info.value.field in {"sigma_s", "frame_period_s"}


@pytest.mark.parametrize(("frame_period_s", "sigma_s"), [(0.1, 0.2), (0.19, 0.2), (0.39, 0.4)])
def test_sigma_above_frame_period_is_accepted(frame_period_s: float, sigma_s: float) -> None:
    space = StateSpace.from_config(frame_period_s=frame_period_s, sigma_s=sigma_s)
    assert space.frame_period_s == frame_period_s


def test_sigma_one_ulp_above_frame_period_is_accepted() -> None:
    # sigma = 0.2 exactly (the decimal setting) > delta = the float just below 0.2.
    delta = float(np.nextafter(0.2, 0.0))
    assert Fraction(repr(0.2)) > Fraction(delta)
    space = StateSpace.from_config(frame_period_s=delta, sigma_s=0.2)
    assert space.n_intervals == 8


@pytest.mark.parametrize("frame_period_s", [0.0, -1.0 / 15.0, math.inf, math.nan])
def test_frame_period_not_positive_finite_is_rejected(frame_period_s: float) -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(frame_period_s=frame_period_s)
    assert info.value.field == "frame_period_s"


def test_direct_construction_validates_too() -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace(
            frame_period_s=1.0 / 15.0, detect_s=2.4, deadline_s=0.8, n_intervals=8, conflict_state=9
        )
    assert info.value.field == "conflict_state"
    with pytest.raises(InvalidParameterError) as info:
        StateSpace(
            frame_period_s=1.0 / 15.0,
            detect_s=2.4,
            deadline_s=0.8,
            n_intervals=True,
            conflict_state=1,
        )
    assert info.value.field == "n_intervals"


def test_error_carries_value_and_message() -> None:
    with pytest.raises(InvalidParameterError) as info:
        StateSpace.from_config(sigma_s=0.3)
    assert info.value.value == 0.3
    assert "sigma_s" in str(info.value)


# ---------------------------------------------------------------------------------------------
# Interval boundaries (eq. 6, right-closed)
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("ttc_s", "expected_state"),
    [
        (math.inf, 0),
        (100.0, 0),
        (2.4, 0),  # TTA = -2.4 <= -detect: free driving
        (2.39, 1),
        (2.2, 1),  # TTA = -2.2 is the right end of state 1
        (2.1, 2),
        (2.0, 2),
        (1.8, 3),
        (1.6, 4),
        (1.4, 5),
        (1.2, 6),
        (1.0, 7),
        (0.8, 8),  # TTA = -0.8 = -deadline: not yet a crash
        (0.79, 9),
        (0.0, 9),  # contact
    ],
)
def test_state_of_ttc_at_edges(ttc_s: float, expected_state: int) -> None:
    space = _default()
    assert int(space.state_of_ttc(ttc_s)) == expected_state
    assert int(space.state_of_tta(-ttc_s)) == expected_state


@pytest.mark.parametrize("edge_s", [2.4, 2.2, 2.0, 1.8, 1.6, 1.4, 1.2, 1.0, 0.8])
def test_state_changes_exactly_at_each_edge(edge_s: float) -> None:
    # At an edge TTA = -edge closes the lower state; one ulp shorter TTC is the next state.
    space = _default()
    below = float(np.nextafter(edge_s, 0.0))
    above = float(np.nextafter(edge_s, math.inf))
    at_state = _reference_state(edge_s, 2.4, 0.8, 8)
    states = space.state_of_ttc(np.array([above, edge_s, below]))
    assert states.tolist() == [at_state, at_state, at_state + 1]


def test_state_of_ttc_vectorised_shape_and_dtype() -> None:
    space = _default()
    ttc = np.array([[3.0, 2.0], [1.4, 0.5]])
    states = space.state_of_ttc(ttc)
    assert states.dtype == np.int64
    assert states.shape == (2, 2)
    assert states.tolist() == [[0, 2], [5, 9]]


def test_state_of_ttc_rejects_nan() -> None:
    with pytest.raises(InvalidParameterError) as info:
        _default().state_of_ttc([3.0, math.nan])
    assert info.value.field == "ttc_s"


def test_tta_intervals_default() -> None:
    edges = [-2.4, -2.2, -2.0, -1.8, -1.6, -1.4, -1.2, -1.0, -0.8]
    expected = np.array(
        [[-math.inf, -2.4], *itertools.pairwise(edges), [-0.8, 0.0]],
        dtype=np.float64,
    )
    intervals = _default().tta_intervals_s
    assert intervals.shape == (10, 2)
    # Edges are the nearest floats to the decimals -2.4, -2.2, ...: exact equality is the claim.
    np.testing.assert_array_equal(intervals, expected)


def test_tta_intervals_hold_their_states() -> None:
    space = StateSpace.from_config(n_intervals=5, conflict_state=3)
    intervals = space.tta_intervals_s
    for state, (low, high) in enumerate(intervals):
        assert int(space.state_of_tta(high)) == state  # right-closed
        if math.isfinite(low):
            assert int(space.state_of_tta(low)) == state - 1  # left-open


def test_tta_values_default() -> None:
    # State 0 counts as -detect, 1..D at interval midpoints, crash at -deadline / 2 (docs/model.md,
    # section 7).
    expected = [-2.4, -2.3, -2.1, -1.9, -1.7, -1.5, -1.3, -1.1, -0.9, -0.4]
    # A midpoint is a float sum and halving of two edges: within a few ulps of the decimal.
    np.testing.assert_allclose(_default().tta_values_s, expected, rtol=1e-15, atol=0.0)


def test_tta_values_lie_in_their_intervals() -> None:
    space = StateSpace.from_config(detect_s=3.0, deadline_s=0.5, n_intervals=10, conflict_state=4)
    values = space.tta_values_s
    assert values.shape == (space.n_intervals + 2,)
    assert space.state_of_tta(values).tolist() == list(range(space.n_intervals + 2))


# ---------------------------------------------------------------------------------------------
# Property: state_of_ttc is the exact classification of docs/model.md, section 2
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _DecimalConfig:
    detect_s: float
    deadline_s: float
    sigma_s: float
    n_intervals: int
    conflict_state: int


@st.composite
def _decimal_configs(draw: st.DrawFn) -> _DecimalConfig:
    """Configs written in hundredths of a second, so every edge is a short decimal."""
    deadline_cs = draw(st.integers(1, 300))
    sigma_cs = draw(st.integers(7, 80))  # sigma > delta = 1/15 s
    n_intervals = draw(st.integers(1, 15))
    detect = Fraction(deadline_cs + n_intervals * sigma_cs, 100)
    return _DecimalConfig(
        detect_s=float(detect),
        deadline_s=float(Fraction(deadline_cs, 100)),
        sigma_s=float(Fraction(sigma_cs, 100)),
        n_intervals=n_intervals,
        conflict_state=draw(st.integers(1, n_intervals)),
    )


@st.composite
def _config_and_ttcs(draw: st.DrawFn) -> tuple[_DecimalConfig, list[float]]:
    config = draw(_decimal_configs())
    edges = [
        float(e) for e in _exact_ttc_edges(config.detect_s, config.deadline_s, config.n_intervals)
    ]
    near_edge = st.sampled_from(edges).flatmap(
        lambda e: st.sampled_from(
            [e, float(np.nextafter(e, 0.0)), float(np.nextafter(e, math.inf))]
        )
    )
    hundredths = st.integers(0, int(200 * config.detect_s)).map(lambda n: float(Fraction(n, 100)))
    anywhere = st.floats(0.0, 2.0 * config.detect_s, allow_nan=False)
    ttcs = draw(
        st.lists(
            st.one_of(near_edge, hundredths, anywhere, st.just(math.inf)), min_size=1, max_size=30
        )
    )
    return config, ttcs


@given(_config_and_ttcs(), st.booleans())
def test_state_of_ttc_matches_exact_rational_classification(
    case: tuple[_DecimalConfig, list[float]], by_sigma: bool
) -> None:
    config, ttcs = case
    if by_sigma:
        space = StateSpace.from_config(
            detect_s=config.detect_s,
            deadline_s=config.deadline_s,
            sigma_s=config.sigma_s,
            conflict_state=config.conflict_state,
        )
    else:
        space = StateSpace.from_config(
            detect_s=config.detect_s,
            deadline_s=config.deadline_s,
            n_intervals=config.n_intervals,
            conflict_state=config.conflict_state,
        )
    assert space.n_intervals == config.n_intervals
    expected = [
        _reference_state(ttc, config.detect_s, config.deadline_s, config.n_intervals)
        for ttc in ttcs
    ]
    assert space.state_of_ttc(np.array(ttcs)).tolist() == expected
    assert space.state_of_tta(-np.array(ttcs)).tolist() == expected


@given(_decimal_configs(), st.data())
def test_conflict_state_is_the_state_holding_minus_threshold(
    config: _DecimalConfig, data: st.DataObject
) -> None:
    deadline_cs = round(config.deadline_s * 100)
    detect_cs = round(config.detect_s * 100)
    threshold = float(Fraction(data.draw(st.integers(deadline_cs, detect_cs - 1)), 100))
    space = StateSpace.from_config(
        detect_s=config.detect_s,
        deadline_s=config.deadline_s,
        sigma_s=config.sigma_s,
        conflict_threshold_s=threshold,
    )
    expected = _reference_state(threshold, config.detect_s, config.deadline_s, config.n_intervals)
    assert 1 <= expected <= config.n_intervals
    assert space.conflict_state == expected


@given(
    st.floats(0.05, 5.0),
    st.floats(0.07, 1.0),
    st.integers(1, 20),
    st.lists(st.floats(0.0, 30.0), min_size=1, max_size=20),
)
def test_state_of_ttc_matches_exact_classification_for_any_floats(
    deadline_s: float, width_s: float, n_intervals: int, ttcs: list[float]
) -> None:
    # Arbitrary float settings: edges need not be short decimals, so a TTC that equals the
    # float nearest an inexact edge is ambiguous (it is not the edge); leave those out.
    detect_s = deadline_s + n_intervals * width_s
    assume(detect_s > deadline_s)
    space = StateSpace.from_config(
        detect_s=detect_s, deadline_s=deadline_s, n_intervals=n_intervals, conflict_state=1
    )
    rounded_edges = {float(e) for e in _exact_ttc_edges(detect_s, deadline_s, n_intervals)}
    kept = [ttc for ttc in ttcs if ttc not in rounded_edges]
    expected = [_reference_state(ttc, detect_s, deadline_s, n_intervals) for ttc in kept]
    assert space.state_of_ttc(np.array(kept, dtype=np.float64)).tolist() == expected


# ---------------------------------------------------------------------------------------------
# The caller's limit on D, checked from the settings before anything of size D is built
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("settings", "field", "n_intervals"),
    [
        # (1e260 - 1e-132) / 0.2 at 50 digits: 5e260 exactly, far beyond float64's integers.
        ({"detect_s": 1e260, "deadline_s": 1e-132}, "detect_s", 5 * 10**260),
        ({"n_intervals": 10**9, "frame_period_s": 1e-12}, "n_intervals", 10**9),
        ({"sigma_s": 1e-10, "frame_period_s": 1e-12}, "sigma_s", 16 * 10**9),
        ({"detect_s": 1e300, "deadline_s": 1.0, "sigma_s": 1e-300}, "sigma_s", 10**600),
    ],
)
def test_a_d_over_the_limit_names_its_setting_and_the_exact_d(
    settings: dict[str, float], field: str, n_intervals: int
) -> None:
    with pytest.raises(StateSpaceTooLargeError) as raised:
        StateSpace.from_config(**settings, max_intervals=200)  # type: ignore[arg-type]
    assert (raised.value.field, raised.value.n_intervals, raised.value.limit) == (
        field,
        n_intervals,
        200,
    )
    assert "limit of 200" in str(raised.value)


@given(
    sigma_cs=st.integers(1, 40),
    n_intervals=st.integers(1, 60),
    limit=st.integers(1, 60),
    by_sigma=st.booleans(),
)
def test_the_limit_refuses_exactly_the_spaces_over_it(
    sigma_cs: int, n_intervals: int, limit: int, by_sigma: bool
) -> None:
    # detect = deadline + D sigma in hundredths of a second, so both forms give the same D.
    settings: dict[str, float | int] = {
        "frame_period_s": 0.001,
        "deadline_s": 0.5,
        "detect_s": float(Fraction(50 + n_intervals * sigma_cs, 100)),
        "conflict_state": 1,
    }
    if by_sigma:
        settings["sigma_s"] = float(Fraction(sigma_cs, 100))
    else:
        settings["n_intervals"] = n_intervals
    unlimited = StateSpace.from_config(**settings)  # type: ignore[arg-type]
    assert unlimited.n_intervals == n_intervals
    if n_intervals > limit:
        with pytest.raises(StateSpaceTooLargeError) as raised:
            StateSpace.from_config(**settings, max_intervals=limit)  # type: ignore[arg-type]
        assert raised.value.n_intervals == n_intervals
        assert raised.value.field == ("sigma_s" if by_sigma else "n_intervals")
    else:
        assert StateSpace.from_config(**settings, max_intervals=limit) == unlimited  # type: ignore[arg-type]
