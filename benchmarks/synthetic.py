"""Synthetic car-following telemetry for benchmarks: smooth, plausible, reproducible."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import signal

FRAME_PERIOD_S = 1.0 / 15.0


def car_following_columns(
    n_frames: int, n_trips: int, *, seed: int = 0
) -> tuple[dict[str, NDArray[np.float64]], NDArray[np.int64]]:
    """Columns of `n_trips` back-to-back trips and the trip starts (ending with n_frames).

    The leader's speed, the closing speed and the gap are smoothed noise (first-order filters
    with time constants of seconds), tuned so that a few percent of the frames fall in the
    risk states 1..D and contacts happen; about a tenth of the frames have no leader.
    Timestamps restart at 0 with every trip.
    """
    rng = np.random.default_rng(seed)
    starts = np.linspace(0, n_frames, n_trips + 1).astype(np.int64)
    frame_in_trip = np.arange(n_frames) - np.repeat(starts[:-1], np.diff(starts))
    t_s = frame_in_trip * FRAME_PERIOD_S

    def smooth(scale: float, time_constant_s: float) -> NDArray[np.float64]:
        pole = np.exp(-FRAME_PERIOD_S / time_constant_s)
        noise = rng.standard_normal(n_frames) * scale * np.sqrt(1 - pole**2)
        return np.asarray(signal.lfilter([1.0], [1.0, -pole], noise), dtype=np.float64)

    v_lead = np.clip(14.0 + smooth(4.0, 20.0), 0.0, None)
    closing = smooth(2.5, 3.0)
    v_follow = np.clip(v_lead + closing, 0.0, None)
    gap = np.clip(12.0 + smooth(6.0, 8.0), 0.0, None)
    x_follow = np.cumsum(v_follow * FRAME_PERIOD_S)
    length = np.full(n_frames, 4.5)
    x_lead = x_follow + length + gap
    no_leader = smooth(1.0, 10.0) > 1.3
    x_lead[no_leader] = np.nan
    v_lead_col = v_lead.copy()
    v_lead_col[no_leader] = np.nan
    length[no_leader] = np.nan
    columns = {
        "t_s": t_s,
        "x_follow_m": x_follow,
        "v_follow_mps": v_follow,
        "x_lead_m": x_lead,
        "v_lead_mps": v_lead_col,
        "length_m": length,
    }
    return columns, starts
