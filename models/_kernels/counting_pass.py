"""The counting pass: telemetry rows of many trips to their transition counts
(docs/model.md, sections 1 and 3).

`count_rows` runs over rows of any number of trips in any interleaving, carrying each trip's
state from row to row and from call to call; `close_trips` ends trips (the terminal transition
of a last segment in state 0, or its truncation). Both work on the per-trip arrays whose
columns are the `CARRY_*` and `SUMMARY_*` constants below, which is why they share a module.

A frame that breaks a rule of docs/model.md, section 1 stops the pass with a code in `error[0]` and
the row in `error[1]`. Each code is defined with the field and reason it reports, and
`telemetry_error` turns the pair into the `InvalidTelemetryError` that names them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numba
import numpy as np
from numpy.typing import NDArray

from models.errors import InvalidTelemetryError

# Telemetry sources (which columns define the TTC).
SOURCE_POSITIONS = 0
SOURCE_GAP = 1
SOURCE_TTC = 2

#: The field and reason each frame-error code reports (`telemetry_error`).
_REASONS: dict[int, tuple[str, str]] = {}


def _code(number: int, field: str, reason: str) -> int:
    """Frame-error code `number`, kept with the field and reason it reports."""
    _REASONS[number] = (field, reason)
    return number


# Frame-error codes of count_rows: the first rule of docs/model.md, section 1 a frame
# breaks.
OK = 0
T_NOT_FINITE = _code(1, "t_s", "must be a finite number")
T_NOT_INCREASING = _code(2, "t_s", "timestamps must increase strictly")
X_FOLLOW_NOT_FINITE = _code(3, "x_follow_m", "must be a finite number")
V_FOLLOW_NOT_FINITE = _code(4, "v_follow_mps", "must be a finite number")
V_FOLLOW_NEGATIVE = _code(5, "v_follow_mps", "speeds must be >= 0")
X_LEAD_INFINITE = _code(6, "x_lead_m", "must be finite, or null when there is no leader")
V_LEAD_MISSING = _code(7, "v_lead_mps", "is required when a leader is present")
V_LEAD_NOT_FINITE = _code(8, "v_lead_mps", "must be a finite number")
V_LEAD_NEGATIVE = _code(9, "v_lead_mps", "speeds must be >= 0")
V_LEAD_WITHOUT_LEADER = _code(10, "v_lead_mps", "must be null when there is no leader")
LENGTH_MISSING = _code(11, "length_m", "is required when a leader is present")
LENGTH_NOT_FINITE = _code(12, "length_m", "must be a finite number")
LENGTH_NEGATIVE = _code(13, "length_m", "must be >= 0")
GAP_INFINITE = _code(14, "gap_m", "must be finite, or null when there is no leader")
TTC_INFINITE = _code(15, "ttc_s", "must be finite, or null when not approaching")
TTC_NEGATIVE = _code(16, "ttc_s", "must be >= 0")


def telemetry_error(code: int, row: int) -> InvalidTelemetryError:
    """The error of a pass that stopped with frame-error `code` at `row`."""
    field, reason = _REASONS[code]
    return InvalidTelemetryError(field, row, reason)


# Per-trip summary columns written by count_rows.
SUMMARY_SEGMENTS = 0
SUMMARY_TRUNCATED_SEGMENTS = 1
SUMMARY_CRASHES = 2
SUMMARY_SKIPPED_FRAMES = 3
SUMMARY_WIDTH = 4


def _state_of_ttc_py(ttc: float, edges_ascending: NDArray[np.float64], D: int) -> int:
    """D + 1 - (number of edges <= ttc): the binary search of StateSpace.state_of_ttc."""
    lo = 0
    hi = D + 1
    while lo < hi:
        mid = (lo + hi) >> 1
        if edges_ascending[mid] <= ttc:
            lo = mid + 1
        else:
            hi = mid
    return D + 1 - lo


def _frame_error_py(
    source: int,
    k: int,
    x_follow: NDArray[np.float64],
    v_follow: NDArray[np.float64],
    x_lead: NDArray[np.float64],
    v_lead: NDArray[np.float64],
    length: NDArray[np.float64],
    gap_in: NDArray[np.float64],
    ttc_in: NDArray[np.float64],
) -> int:
    """Why frame k is invalid: the code of the first rule of docs/model.md, section 1
    it breaks.

    Only called once the counting pass has found the frame invalid, so it may be slow.
    """
    if source == SOURCE_TTC:
        ttc = ttc_in[k]
        if math.isnan(ttc):
            return OK
        if math.isinf(ttc):
            return TTC_INFINITE
        if ttc < 0.0:
            return TTC_NEGATIVE
        return OK
    vf = v_follow[k]
    if not math.isfinite(vf):
        return V_FOLLOW_NOT_FINITE
    if vf < 0.0:
        return V_FOLLOW_NEGATIVE
    if source == SOURCE_POSITIONS:
        xf = x_follow[k]
        if not math.isfinite(xf):
            return X_FOLLOW_NOT_FINITE
        xl = x_lead[k]
        if math.isnan(xl):
            if not math.isnan(v_lead[k]):
                return V_LEAD_WITHOUT_LEADER
            return OK
        if math.isinf(xl):
            return X_LEAD_INFINITE
        ln = length[k]
        if math.isnan(ln):
            return LENGTH_MISSING
        if math.isinf(ln):
            return LENGTH_NOT_FINITE
        if ln < 0.0:
            return LENGTH_NEGATIVE
    else:
        gap = gap_in[k]
        if math.isnan(gap):
            if not math.isnan(v_lead[k]):
                return V_LEAD_WITHOUT_LEADER
            return OK
        if math.isinf(gap):
            return GAP_INFINITE
    vl = v_lead[k]
    if math.isnan(vl):
        return V_LEAD_MISSING
    if math.isinf(vl):
        return V_LEAD_NOT_FINITE
    if vl < 0.0:
        return V_LEAD_NEGATIVE
    return OK


# Per-trip state carried between rows (and between chunks) by count_rows, in `carry`.
CARRY_PREVIOUS = 0  # state of the trip's previous frame in the chain; -1 at a segment start
CARRY_SKIPPING = 1  # 1 after a crash, until the next frame in state 0
CARRY_LAST_FRAME = 2  # row index of the trip's previous frame in this chunk; -1 if none
CARRY_STARTED = 3  # 1 once the trip has had a frame
CARRY_CHUNK = 4  # the last chunk that touched the trip (its LAST_FRAME is valid in that one)
CARRY_WIDTH = 5


def _count_rows_py(
    source: int,
    t: NDArray[np.float64],
    x_follow: NDArray[np.float64],
    v_follow: NDArray[np.float64],
    x_lead: NDArray[np.float64],
    v_lead: NDArray[np.float64],
    length: NDArray[np.float64],
    gap_in: NDArray[np.float64],
    ttc_in: NDArray[np.float64],
    trip_of_row: NDArray[np.int64],
    edges_ascending: NDArray[np.float64],
    max_step_s: float,
    chunk: int,
    carry: NDArray[np.int64],
    last_t: NDArray[np.float64],
    counts: NDArray[np.int64],
    state_frames: NDArray[np.int64],
    summary: NDArray[np.int64],
    min_ttc: NDArray[np.float64],
    n_frames: NDArray[np.int64],
    touched: NDArray[np.int64],
    saved_carry: NDArray[np.int64],
    saved_last_t: NDArray[np.float64],
    saved_counts: NDArray[np.int64],
    saved_state_frames: NDArray[np.int64],
    saved_summary: NDArray[np.int64],
    saved_min_ttc: NDArray[np.float64],
    saved_n_frames: NDArray[np.int64],
    record_state0: bool,
    state0_from: NDArray[np.int64],
    state0_to: NDArray[np.int64],
    state0_stays: NDArray[np.bool_],
    error: NDArray[np.int64],
) -> int:
    """One pass over rows of any number of trips, in any interleaving (docs/model.md,
    sections 1 and 3).

    Row k belongs to trip `trip_of_row[k]`, an index into the per-trip outputs: `counts`
    (trips x (D+3) x (D+3)), `state_frames` (frames per state 0..D+1), `summary` (segments,
    truncated segments, crash events, skipped frames), `min_ttc`, and the state carried from
    row to row, `carry` and `last_t`, and `n_frames`. A trip's rows must come in time order.
    Because the state is carried, a trip may arrive over several calls (chunks, numbered by
    `chunk`, each new one higher) and is counted exactly as if it had come in one;
    `close_trips` then ends it (terminal transition or truncation). A new trip's state is
    `CARRY_PREVIOUS = -1`, `CARRY_LAST_FRAME = -1`, `CARRY_CHUNK = -1`, the rest 0.

    The first time a chunk touches a trip, the trip's state is copied to the `saved_*` arrays
    at position `error[2]` (then incremented) and the trip to `touched`, so that the caller can
    undo the chunk.

    With `record_state0`, each observation of state 0 followed by another frame of the chain
    is written to `state0_from` (the row of the state-0 frame, -1 if it was in an earlier
    chunk), `state0_to` (the row that follows it) and `state0_stays` (whether that row is in
    state 0), for per-frame densities; the return value is their number. On invalid input,
    `error` gets (code, row index) and the pass stops.
    """
    D = edges_ascending.shape[0] - 1
    crash = D + 1
    terminal = D + 2
    n_obs = 0
    current = -1
    # The current trip's state lives in locals while its rows run back to back.
    previous = -1
    skipping = False
    last_frame = -1
    started = False
    previous_t = 0.0
    smallest = math.inf
    segments = 0
    truncated = 0
    crashes = 0
    skipped = 0
    for k in range(t.shape[0]):
        trip = trip_of_row[k]
        if trip != current:
            if current >= 0:
                carry[current, CARRY_PREVIOUS] = previous
                carry[current, CARRY_SKIPPING] = skipping
                carry[current, CARRY_LAST_FRAME] = last_frame
                carry[current, CARRY_STARTED] = started
                last_t[current] = previous_t
                min_ttc[current] = smallest
                summary[current, SUMMARY_SEGMENTS] = segments
                summary[current, SUMMARY_TRUNCATED_SEGMENTS] = truncated
                summary[current, SUMMARY_CRASHES] = crashes
                summary[current, SUMMARY_SKIPPED_FRAMES] = skipped
            current = trip
            if carry[trip, CARRY_CHUNK] != chunk:
                slot = error[2]
                touched[slot] = trip
                saved_carry[slot] = carry[trip]
                saved_last_t[slot] = last_t[trip]
                saved_counts[slot] = counts[trip]
                saved_state_frames[slot] = state_frames[trip]
                saved_summary[slot] = summary[trip]
                saved_min_ttc[slot] = min_ttc[trip]
                saved_n_frames[slot] = n_frames[trip]
                error[2] = slot + 1
                carry[trip, CARRY_CHUNK] = chunk
                carry[trip, CARRY_LAST_FRAME] = -1
            previous = carry[trip, CARRY_PREVIOUS]
            skipping = carry[trip, CARRY_SKIPPING] != 0
            last_frame = carry[trip, CARRY_LAST_FRAME]
            started = carry[trip, CARRY_STARTED] != 0
            previous_t = last_t[trip]
            smallest = min_ttc[trip]
            segments = summary[trip, SUMMARY_SEGMENTS]
            truncated = summary[trip, SUMMARY_TRUNCATED_SEGMENTS]
            crashes = summary[trip, SUMMARY_CRASHES]
            skipped = summary[trip, SUMMARY_SKIPPED_FRAMES]
        tk = t[k]
        if not math.isfinite(tk):
            error[0] = T_NOT_FINITE
            error[1] = k
            return n_obs
        if started:
            step = tk - previous_t
            if not step > 0.0:
                error[0] = T_NOT_INCREASING
                error[1] = k
                return n_obs
            if step > max_step_s:
                # A gap in the frames ends the segment; the gap is not a transition.
                if previous == 0:
                    counts[trip, 0, terminal] += 1
                elif previous > 0:
                    truncated += 1
                previous = -1
                segments += 1
        else:
            segments += 1
            started = True
        previous_t = tk
        this_frame = last_frame
        last_frame = k
        n_frames[trip] += 1
        # TTC of the frame (eq. 1): +inf when not approaching, NaN when invalid.
        # Written out here rather than called: a helper costs a factor of four.
        if source == SOURCE_TTC:
            ttc = ttc_in[k]
            if ttc != ttc:
                ttc = math.inf  # null: not approaching
            elif not 0.0 <= ttc < math.inf:
                ttc = math.nan
        else:
            vf = v_follow[k]
            vl = v_lead[k]
            if source == SOURCE_POSITIONS:
                xf = x_follow[k]
                xl = x_lead[k]
                ln = length[k]
                present = xl == xl  # a leader is present unless x_lead_m is null
                valid = -math.inf < xf < math.inf and (
                    (-math.inf < xl < math.inf and 0.0 <= ln < math.inf) if present else True
                )
                gap = xl - xf - ln
            else:
                gap = gap_in[k]
                present = gap == gap
                valid = -math.inf < gap < math.inf if present else True
            valid = (
                valid and 0.0 <= vf < math.inf and (0.0 <= vl < math.inf if present else vl != vl)
            )
            if not valid:
                ttc = math.nan
            elif not present:
                ttc = math.inf
            elif gap <= 0.0:
                ttc = 0.0  # contact
            else:
                closing = vf - vl
                ttc = gap / closing if closing > 0.0 else math.inf
        if ttc != ttc:
            error[0] = _frame_error(
                source, k, x_follow, v_follow, x_lead, v_lead, length, gap_in, ttc_in
            )
            error[1] = k
            return n_obs
        smallest = min(smallest, ttc)
        state = _state_of_ttc(ttc, edges_ascending, D)
        state_frames[trip, state] += 1
        if skipping:
            if state != 0:
                skipped += 1
                continue
            skipping = False  # the chain restarts here, without a transition into it
            previous = 0
            continue
        if previous >= 0:
            counts[trip, previous, state] += 1
            if record_state0 and previous == 0:
                state0_from[n_obs] = this_frame
                state0_to[n_obs] = k
                state0_stays[n_obs] = state == 0
                n_obs += 1
            if state == crash:
                crashes += 1
                skipping = True
                previous = -1
                continue
        elif state == crash:
            # A segment that opens in contact: no crash was observed; wait for state 0.
            skipping = True
            skipped += 1
            continue
        previous = state
    if current >= 0:
        carry[current, CARRY_PREVIOUS] = previous
        carry[current, CARRY_SKIPPING] = skipping
        carry[current, CARRY_LAST_FRAME] = last_frame
        carry[current, CARRY_STARTED] = started
        last_t[current] = previous_t
        min_ttc[current] = smallest
        summary[current, SUMMARY_SEGMENTS] = segments
        summary[current, SUMMARY_TRUNCATED_SEGMENTS] = truncated
        summary[current, SUMMARY_CRASHES] = crashes
        summary[current, SUMMARY_SKIPPED_FRAMES] = skipped
    return n_obs


def _close_trips_py(
    trips: NDArray[np.int64],
    carry: NDArray[np.int64],
    counts: NDArray[np.int64],
    summary: NDArray[np.int64],
) -> None:
    """End trips: the last segment ends in state 0 (terminal transition) or is truncated."""
    terminal = counts.shape[1] - 1
    for i in range(trips.shape[0]):
        trip = trips[i]
        previous = carry[trip, CARRY_PREVIOUS]
        if previous == 0:
            counts[trip, 0, terminal] += 1
        elif previous > 0:
            summary[trip, SUMMARY_TRUNCATED_SEGMENTS] += 1
        carry[trip, CARRY_PREVIOUS] = -1


_jit = numba.njit(cache=True, nogil=True)

# Helpers first: the kernels resolve these globals when they compile, on first call.
_inline = numba.njit(cache=True, nogil=True, inline="always")
_state_of_ttc = _inline(_state_of_ttc_py)
_frame_error = _jit(_frame_error_py)

count_rows = cast(Callable[..., int], _jit(_count_rows_py))
close_trips = cast(Callable[..., None], _jit(_close_trips_py))
