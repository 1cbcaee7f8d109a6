"""warm_up loads the very kernels that real calls use: nothing compiles after it."""

from __future__ import annotations

import numpy as np

from models import (
    RiskChain,
    StateSpace,
    Telemetry,
    TripCounter,
    _kernels,
    count_trip,
    exit_analysis,
    warm_up,
)

KERNELS = (_kernels.count_rows, _kernels.close_trips, _kernels.solve_exits)


def variants() -> list[int]:
    """How many compiled variants each kernel holds."""
    return [len(kernel.signatures) for kernel in KERNELS]  # type: ignore[union-attr]


def test_real_calls_after_warm_up_need_no_other_compiled_variant() -> None:
    warm_up()
    before = variants()
    assert all(count >= 1 for count in before)
    space = StateSpace.from_config(n_intervals=12)
    rng = np.random.default_rng(5)
    n = 500
    gap = 30.0 + np.cumsum(rng.normal(0.0, 0.5, n))
    v_follow = np.full(n, 20.0)
    v_lead = v_follow + rng.normal(0.0, 1.0, n)
    telemetry = Telemetry.from_columns(
        np.arange(n) * space.frame_period_s, gap_m=gap, v_follow_mps=v_follow, v_lead_mps=v_lead
    )
    count_trip(telemetry, space)
    count_trip(telemetry, space, density_veh_per_km=25.0)
    counter = TripCounter(space)
    trips = [counter.open(), counter.open()]
    counter.add(telemetry, np.repeat(trips, [200, 300]), density_veh_per_km=np.full(n, 12.0))
    for trip in trips:
        counter.finish(trip)
    exit_analysis(RiskChain.from_parameters(space, alpha=0.05, beta=0.2, p0=0.7, p3=0.02))
    assert variants() == before
