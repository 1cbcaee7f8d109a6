"""The chain at a point of its parameters, and the state spaces quotes price under: pure
functions of their arguments, memoised in the process's byte-bounded store (`memo`)."""

from __future__ import annotations

from collections.abc import Sequence

from app.schemas.common import ResolvedStateSpace
from app.schemas.profiles import ProfileOut
from app.schemas.quotes import QuoteRequest
from app.services.field_errors import fields_under
from app.services.memo import memoised
from app.services.stored_profiles import p0_model_from
from models import RiskChain, StateSpace, exit_analysis

#: A stored state space: frame period, Thrd_detect, Thrd_deadline, D and c.
_ConfigKey = tuple[float, float, float, int, int]


@memoised
def _state_space(
    config: _ConfigKey, conflict_state: int | None, conflict_threshold_s: float | None
) -> StateSpace:
    """The profile's state space, or the same with another conflict state (memoised: building
    one checks its decimal edges, which costs more than the rest of a quote)."""
    frame_period_s, detect_s, deadline_s, n_intervals, stored_conflict_state = config
    if conflict_state is None and conflict_threshold_s is None:
        return StateSpace(
            frame_period_s=frame_period_s,
            detect_s=detect_s,
            deadline_s=deadline_s,
            n_intervals=n_intervals,
            conflict_state=stored_conflict_state,
        )
    return StateSpace.from_config(
        frame_period_s=frame_period_s,
        detect_s=detect_s,
        deadline_s=deadline_s,
        n_intervals=n_intervals,
        conflict_state=conflict_state,
        conflict_threshold_s=conflict_threshold_s,
    )


def _config_key(config: ResolvedStateSpace) -> _ConfigKey:
    return (
        config.frame_period_s,
        config.detect_s,
        config.deadline_s,
        config.n_intervals,
        config.conflict_state,
    )


def stored_space(config: ResolvedStateSpace) -> StateSpace:
    """The state space a profile or a prior was made under."""
    return _state_space(_config_key(config), None, None)


def space_for(config: ResolvedStateSpace, request: QuoteRequest) -> StateSpace:
    """The state space a quote prices under: the stored one, or its overrides'."""
    key = _config_key(config)
    overrides = request.overrides
    if overrides and (overrides.conflict_state or overrides.conflict_threshold_s):
        with fields_under("overrides"):
            return _state_space(key, overrides.conflict_state, overrides.conflict_threshold_s)
    return _state_space(key, None, None)


@memoised
def exit_figures(
    space: StateSpace, alpha: float, beta: float, p0: float, p3: float
) -> tuple[float, float]:
    """h(0) and the expected trip length (s) of the chain with these parameters: a pure
    function, so memoised. It raises on parameters that make no chain (never cached)."""
    chain = RiskChain.from_parameters(space, alpha=alpha, beta=beta, p0=p0, p3=p3)
    analysis = exit_analysis(chain)
    return analysis.h0, analysis.expected_trip_s


def mle_p0(profile: ProfileOut, densities: Sequence[float | None]) -> tuple[float, ...]:
    """p0 per traffic item from the profile's density model at its MLE (None: the reference
    density); a density it refuses is an error under that item."""
    assert profile.p0_model is not None  # a profile whose MLE prices has one
    model = p0_model_from(profile.p0_model)
    p0s = []
    for index, density in enumerate(densities):
        with fields_under(f"traffic[{index}]" if density is not None else ""):
            p0s.append(model.p0(density))
    return tuple(p0s)
