"""Load the compiled kernels before they are needed.

numba compiles each kernel on its first call, or loads it from its on-disk cache, which still
takes about half a second per process. A service calls `warm_up` as it starts, so that its
first trip, batch or quote does not pay for it.

It imports nothing that only calibrations need: statsmodels (with pandas) is imported by a
service's first calibration, which then freezes it out of the collector's full passes as
start-up froze the rest (`app.lazy_imports`).
"""

from __future__ import annotations

import numpy as np

from models.chain import RiskChain
from models.counting import count_trip
from models.credibility import BetaPrior
from models.exit import exit_analysis
from models.quadrature import logit_beta_quadrature
from models.states import StateSpace
from models.telemetry import Telemetry


def warm_up() -> None:
    """Run each compiled kernel once on a tiny input."""
    space = StateSpace.from_config()
    t_s = np.arange(4, dtype=np.float64) * space.frame_period_s
    telemetry = Telemetry.from_columns(t_s, ttc_s=np.array([np.nan, 3.0, 2.0, np.nan]))
    count_trip(telemetry, space, density_veh_per_km=np.full(4, 20.0))
    exit_analysis(RiskChain.from_parameters(space, alpha=0.02, beta=0.3, p0=0.9, p3=0.01))
    logit_beta_quadrature(BetaPrior(2.0, 50.0), 4)
