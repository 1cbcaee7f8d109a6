"""warm_up loads the very kernels that real calls use: nothing compiles after it.

Checked in a fresh interpreter: in the test process other tests have compiled the kernels
already, so the check could not fail there.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

CHECK = textwrap.dedent(
    """
    import json
    import numpy as np
    from models import (
        BetaPrior, RiskChain, StateSpace, Telemetry, TripCounter, count_trip, exit_analysis,
        logit_beta_quadrature, warm_up,
    )
    from models._kernels import counting_pass, exit_solver, lanczos
    from models.quadrature import truncated_beta_jacobi

    kernels = (
        counting_pass.count_rows, counting_pass.close_trips, exit_solver.solve_exits,
        lanczos.lanczos,
    )

    def variants():
        return [len(kernel.signatures) for kernel in kernels]

    cold = variants()
    warm_up()
    warm = variants()
    space = StateSpace.from_config(n_intervals=12)
    rng = np.random.default_rng(5)
    n = 500
    t_s = np.arange(n) * space.frame_period_s
    gap = 30.0 + np.cumsum(rng.normal(0.0, 0.5, n))
    v_follow = np.full(n, 20.0)
    v_lead = v_follow + rng.normal(0.0, 1.0, n)
    x_follow = np.cumsum(v_follow) * space.frame_period_s
    by_gap = Telemetry.from_columns(t_s, gap_m=gap, v_follow_mps=v_follow, v_lead_mps=v_lead)
    by_positions = Telemetry.from_columns(
        t_s, x_follow_m=x_follow, v_follow_mps=v_follow, x_lead_m=x_follow + gap + 4.5,
        v_lead_mps=v_lead, length_m=np.full(n, 4.5),
    )
    readonly = np.full(n, 2.5)
    readonly.flags.writeable = False
    by_ttc = Telemetry.from_columns(t_s, ttc_s=readonly)
    for telemetry in (by_gap, by_positions, by_ttc):
        count_trip(telemetry, space)
        count_trip(telemetry, space, density_veh_per_km=25.0)
    counter = TripCounter(space)
    trips = [counter.open(), counter.open()]
    counter.add(by_gap, np.repeat(trips, [200, 300]), density_veh_per_km=np.full(n, 12.0))
    for trip in trips:
        counter.finish(trip)
    exit_analysis(RiskChain.from_parameters(space, alpha=0.05, beta=0.2, p0=0.7, p3=0.02))
    logit_beta_quadrature(BetaPrior(3.5, 900.0), 12)
    truncated_beta_jacobi(BetaPrior(40.0, 60.0), 8, 0.2, 0.5)
    print(json.dumps([cold, warm, variants()]))
    """
)


def test_real_calls_after_warm_up_need_no_other_compiled_variant() -> None:
    result = subprocess.run(
        [sys.executable, "-c", CHECK], capture_output=True, text=True, cwd=ROOT, check=True
    )
    cold, warm, used = json.loads(result.stdout.strip().splitlines()[-1])
    assert cold == [0, 0, 0, 0]
    assert all(count >= 1 for count in warm)
    assert used == warm


IMPORTS_CHECK = textwrap.dedent(
    """
    import json, sys
    from models import warm_up

    warm_up()
    print(json.dumps([name for name in ("pandas", "statsmodels") if name in sys.modules]))
    """
)


def test_warm_up_imports_nothing_that_only_calibrations_need() -> None:
    """statsmodels and pandas are imported by a service's first calibration, and frozen then
    (tests/app/test_lazy_imports.py: a later calibration imports nothing)."""
    result = subprocess.run(
        [sys.executable, "-c", IMPORTS_CHECK], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert json.loads(result.stdout.strip().splitlines()[-1]) == []
