"""POST /v1/model/solve: the chain and its exit analysis, nothing stored."""

from __future__ import annotations

import numpy as np
import orjson

from app.schemas.common import finite_or_none
from app.schemas.solve import SolveRequest, SolveResponse, StateOut
from app.services.field_errors import fields_under
from app.services.state_spaces import resolved, space_from_config
from models import (
    InvalidParameterError,
    P0Model,
    RiskChain,
    StateSpace,
    exit_analysis,
    model_risk_entropy,
)


def _state_kinds(space: StateSpace) -> list[str]:
    c = space.conflict_state
    kinds = ["free"]
    kinds += [
        "tension" if i < c else "conflict" if i == c else "relaxation"
        for i in range(1, space.n_intervals + 1)
    ]
    return [*kinds, "crash", "terminal"]


def solve(request: SolveRequest, *, max_intervals: int) -> SolveResponse:
    """Build the chain of eq. 11 from the request and solve h, g, the trip length, H(TTA)."""
    space = space_from_config(request.config, max_intervals=max_intervals)
    if request.p0 is not None:
        p0 = request.p0
    else:
        assert request.p0_model is not None
        p0 = P0Model(
            intercept=request.p0_model.intercept,
            slope_per_veh_per_km=request.p0_model.slope_per_veh_per_km,
            intercept_se=float("nan"),
            slope_se=float("nan"),
            slope_identifiable=True,
            n_observations=0,
        ).p0(request.density_veh_per_km)
    with fields_under(""):
        chain = RiskChain.from_parameters(
            space, alpha=request.alpha, beta=request.beta, p0=p0, p3=request.p3
        )
    analysis = exit_analysis(chain)
    try:
        entropy = model_risk_entropy(space, analysis)
        risk_entropy_s: float | None = entropy.risk_entropy_s
        shannon: float | None = entropy.shannon_entropy_bits
    except InvalidParameterError:
        risk_entropy_s = shannon = None  # trips may never end: no occupancy distribution
    intervals = space.tta_intervals_s
    kinds = _state_kinds(space)
    states = [
        StateOut(
            index=i,
            kind=kinds[i],
            tta_low_s=finite_or_none(intervals[i, 0]) if i <= space.crash_state else None,
            tta_high_s=float(intervals[i, 1]) if i <= space.crash_state else None,
        )
        for i in range(space.n_states)
    ]
    g = analysis.expected_exit_time_frames
    trip_frames = float(analysis.expected_trip_frames[0])
    return SolveResponse(
        config=resolved(space),
        states=states,
        conflict_state=space.conflict_state,
        p0=p0,
        transition_matrix=chain.transition_matrix().tolist(),
        h=[float(v) for v in analysis.exit_probability],
        g_frames=[finite_or_none(v) for v in g],
        g_s=[finite_or_none(v) for v in np.asarray(g) * space.frame_period_s],
        accident_reachable=[bool(v) for v in analysis.accident_reachable],
        trip_terminates=[bool(v) for v in analysis.trip_terminates],
        expected_trip_frames=finite_or_none(trip_frames),
        expected_trip_s=finite_or_none(trip_frames * space.frame_period_s),
        risk_entropy_s=risk_entropy_s,
        shannon_entropy_bits=shannon,
    )


#: The largest D whose answer is computed on the event loop (a few milliseconds); a larger
#: one's dense (D + 3)^2 matrix took up to 100 ms to solve and write there, and is computed in
#: the CPU pool's process (`solved_json`).
INLINE_INTERVALS = 100


def solved_json(request: SolveRequest, *, max_intervals: int) -> bytes:
    """`solve`'s answer as the response's JSON (it may run in the CPU pool's process)."""
    return orjson.dumps(solve(request, max_intervals=max_intervals).model_dump(mode="json"))
