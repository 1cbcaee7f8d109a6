"""Load the compiled kernels before they are needed.

numba compiles each kernel on its first call, or loads it from its on-disk cache, which still
takes about half a second per process. A service calls `warm_up` as it starts, so that its
first trip, batch or quote does not pay for it.

It also fits a tiny calibration, which imports statsmodels (a calibration imports it on first
use), for the same reason and for one more: what a service holds from start-up is frozen out of
the garbage collector's full passes (`app.main`). Imported by the first calibration instead,
statsmodels and pandas added 265,000 references for each full pass to follow, and a pass took
18 to 27 ms instead of 2 to 4 (the quotes' p99).
"""

from __future__ import annotations

import numpy as np

from models.calibration import fit_elastic
from models.chain import RiskChain
from models.counting import count_trip
from models.exit import exit_analysis
from models.states import StateSpace
from models.telemetry import Telemetry


def warm_up() -> None:
    """Run each compiled kernel, and the elastic calibration's GLM, once on a tiny input."""
    space = StateSpace.from_config()
    t_s = np.arange(4, dtype=np.float64) * space.frame_period_s
    telemetry = Telemetry.from_columns(t_s, ttc_s=np.array([np.nan, 3.0, 2.0, np.nan]))
    count_trip(telemetry, space, density_veh_per_km=np.full(4, 20.0))
    exit_analysis(RiskChain.from_parameters(space, alpha=0.02, beta=0.3, p0=0.9, p3=0.01))
    fit_elastic([100.0, 200.0, 300.0], [1, 1, 3], [0.01, 0.02, 0.03])  # imports statsmodels
