"""The discrete TTA state space of eq. 6-7.

Time-to-accident TTA = -TTC lies in [-inf, 0]. With D intervals of width
sigma = (detect - deadline) / D the states are

* state 0, free driving: TTA <= -detect;
* state i = 1..D: -detect + (i-1) sigma < TTA <= -detect + i sigma (right-closed, eq. 6);
* state D+1, crash (absorbing): TTA > -deadline;

and the chain of eq. 11 adds the terminal state T = D+2 (the trip ended safely).

Interval edges are computed once, in exact decimal arithmetic from the shortest decimal form of
each setting, and then rounded to the nearest float: a TTC of exactly 1.4 s lands on the edge
1.4 s however the edge would have been accumulated in binary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from decimal import ROUND_CEILING, Decimal, localcontext

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models.errors import InvalidParameterError, StateSpaceTooLargeError

DEFAULT_FRAME_PERIOD_S = 1.0 / 15.0
DEFAULT_DETECT_S = 2.4
DEFAULT_DEADLINE_S = 0.8
DEFAULT_SIGMA_S = 0.2
DEFAULT_CONFLICT_THRESHOLD_S = 2.0

#: How far (detect - deadline) / sigma may be from a whole number.
_WHOLE_TOLERANCE = Decimal("1e-9")


def _decimal(value: float) -> Decimal:
    """The decimal a person meant by `value`: its shortest round-trip representation."""
    return Decimal(repr(float(value)))


def _require_positive_finite(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise InvalidParameterError(name, value, "must be a finite number > 0")


@dataclass(frozen=True, slots=True)
class StateSpace:
    """The TTA state space and conflict state of one vehicle's chain.

    Build it with `StateSpace.from_config`, which applies the defaults of the paper's experiment
    and accepts the alternative settings (`sigma_s`, `conflict_threshold_s`).
    """

    frame_period_s: float
    detect_s: float
    deadline_s: float
    n_intervals: int
    conflict_state: int
    ttc_edges_s: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _require_positive_finite("frame_period_s", self.frame_period_s)
        _require_positive_finite("detect_s", self.detect_s)
        _require_positive_finite("deadline_s", self.deadline_s)
        if not self.detect_s > self.deadline_s:
            raise InvalidParameterError(
                "deadline_s", self.deadline_s, f"must be below detect_s = {self.detect_s}"
            )
        if isinstance(self.n_intervals, bool) or not isinstance(self.n_intervals, int):
            raise InvalidParameterError("n_intervals", self.n_intervals, "must be an integer")
        if self.n_intervals < 1:
            raise InvalidParameterError("n_intervals", self.n_intervals, "must be >= 1")
        if not self.sigma_s > self.frame_period_s:
            raise InvalidParameterError(
                "sigma_s",
                self.sigma_s,
                f"the interval width must exceed frame_period_s = {self.frame_period_s} (eq. 6)",
            )
        if isinstance(self.conflict_state, bool) or not isinstance(self.conflict_state, int):
            raise InvalidParameterError("conflict_state", self.conflict_state, "must be an integer")
        if not 1 <= self.conflict_state <= self.n_intervals:
            raise InvalidParameterError(
                "conflict_state", self.conflict_state, f"must lie in 1..{self.n_intervals}"
            )
        # detect - i (detect - deadline) / D as one exact fraction per edge over the common
        # denominator D 10^k, rounded to the nearest float by int / int (correctly rounded).
        D = self.n_intervals
        exponent = min(
            0, *(int(_decimal(v).as_tuple().exponent) for v in (self.detect_s, self.deadline_s))
        )
        detect = int(_decimal(self.detect_s).scaleb(-exponent))
        span = detect - int(_decimal(self.deadline_s).scaleb(-exponent))
        denominator = D * 10**-exponent
        edges = [(detect * D - i * span) / denominator for i in range(D)]
        edges.append(self.deadline_s)
        ttc_edges = np.array(edges, dtype=np.float64)
        ttc_edges.flags.writeable = False
        object.__setattr__(self, "ttc_edges_s", ttc_edges)

    @classmethod
    def from_config(
        cls,
        *,
        frame_period_s: float = DEFAULT_FRAME_PERIOD_S,
        detect_s: float = DEFAULT_DETECT_S,
        deadline_s: float = DEFAULT_DEADLINE_S,
        n_intervals: int | None = None,
        sigma_s: float | None = None,
        conflict_state: int | None = None,
        conflict_threshold_s: float | None = None,
        max_intervals: int | None = None,
    ) -> StateSpace:
        """State space from the settings of eq. 6-7, with the paper's defaults.

        D is `n_intervals`, or (detect - deadline) / `sigma_s`, which must be a whole number
        within 1e-9; with neither, sigma = 0.2 s. The conflict state c is `conflict_state`, or
        the state whose interval holds TTA = -`conflict_threshold_s`; with neither, the 2.0 s
        threshold. Giving both forms of a setting is accepted only when they agree.

        With `max_intervals`, a D above it raises `StateSpaceTooLargeError` naming the setting
        that made D large. D is found by arithmetic on the settings (exact decimals, so a ratio
        such as 1e260 / 0.2 neither overflows nor rounds), so the check runs before anything
        of size D is built.
        """
        _require_positive_finite("detect_s", detect_s)
        _require_positive_finite("deadline_s", deadline_s)
        if not detect_s > deadline_s:
            raise InvalidParameterError(
                "deadline_s", deadline_s, f"must be below detect_s = {detect_s}"
            )
        span = _decimal(detect_s) - _decimal(deadline_s)
        D = n_intervals
        if D is not None and (isinstance(D, bool) or not isinstance(D, int) or D < 1):
            raise InvalidParameterError("n_intervals", D, "must be an integer >= 1")
        if D is not None and max_intervals is not None and max_intervals < D:
            raise StateSpaceTooLargeError("n_intervals", D, max_intervals)
        if sigma_s is not None or D is None:
            sigma = DEFAULT_SIGMA_S if sigma_s is None else sigma_s
            _require_positive_finite("sigma_s", sigma)
            with localcontext() as ctx:
                ctx.prec = 50
                ratio = span / _decimal(sigma)
                whole = ratio.to_integral_value()
                if max_intervals is not None and whole > max_intervals:
                    field = "detect_s" if sigma_s is None else "sigma_s"
                    raise StateSpaceTooLargeError(field, int(whole), max_intervals)
                if abs(ratio - whole) > _WHOLE_TOLERANCE or whole < 1:
                    raise InvalidParameterError(
                        "sigma_s",
                        sigma,
                        f"(detect_s - deadline_s) / sigma_s = {float(ratio):.12g} "
                        "must be a whole number >= 1",
                    )
            if D is not None and int(whole) != D:
                raise InvalidParameterError(
                    "n_intervals", D, f"disagrees with sigma_s = {sigma_s} (gives {int(whole)})"
                )
            D = int(whole)
        c = conflict_state
        if conflict_threshold_s is not None or c is None:
            threshold = (
                DEFAULT_CONFLICT_THRESHOLD_S
                if conflict_threshold_s is None
                else conflict_threshold_s
            )
            from_threshold = _conflict_state_for_threshold(
                threshold, detect_s=detect_s, deadline_s=deadline_s, n_intervals=D
            )
            if c is not None and c != from_threshold:
                raise InvalidParameterError(
                    "conflict_state",
                    c,
                    f"disagrees with conflict_threshold_s = {threshold} (state {from_threshold})",
                )
            c = from_threshold
        return cls(
            frame_period_s=frame_period_s,
            detect_s=detect_s,
            deadline_s=deadline_s,
            n_intervals=D,
            conflict_state=c,
        )

    @property
    def sigma_s(self) -> float:
        """Interval width sigma = (detect - deadline) / D, in seconds (decimal arithmetic)."""
        with localcontext() as ctx:
            ctx.prec = 50
            return float((_decimal(self.detect_s) - _decimal(self.deadline_s)) / self.n_intervals)

    @property
    def crash_state(self) -> int:
        """Index of the crash state D+1."""
        return self.n_intervals + 1

    @property
    def terminal_state(self) -> int:
        """Index of the terminal state T = D+2 (trip ended safely)."""
        return self.n_intervals + 2

    @property
    def n_states(self) -> int:
        """Number of states of the extended chain of eq. 11, D+3."""
        return self.n_intervals + 3

    @property
    def tta_intervals_s(self) -> NDArray[np.float64]:
        """(D+2) x 2 array of each state's TTA interval (low, high], with -inf for state 0."""
        edges = -self.ttc_edges_s
        low = np.concatenate(([-np.inf], edges))
        high = np.concatenate((edges, [0.0]))
        return np.column_stack((low, high))

    @property
    def tta_values_s(self) -> NDArray[np.float64]:
        """The TTA value that represents each state 0..D+1 in E[TTA] (docs/model.md, section 7).

        Interval midpoints for 1..D, -detect for state 0 (whose interval is unbounded) and
        -deadline / 2 for the crash state.
        """
        edges = -self.ttc_edges_s
        midpoints = 0.5 * (edges[:-1] + edges[1:])
        return np.concatenate(([-self.detect_s], midpoints, [-0.5 * self.deadline_s]))

    def state_of_ttc(self, ttc_s: ArrayLike) -> NDArray[np.int64]:
        """State of each TTC value (seconds, >= 0, +inf when not approaching).

        TTA = -TTC falls in state i when ttc_edges_s[i] <= TTC < ttc_edges_s[i-1]; TTC >= detect
        is state 0 and TTC < deadline (contact included) the crash state D+1.
        """
        ttc = np.asarray(ttc_s, dtype=np.float64)
        if np.isnan(ttc).any():
            raise InvalidParameterError("ttc_s", "NaN", "TTC must be a number or +inf")
        n_edges_at_or_below = np.searchsorted(self.ttc_edges_s[::-1], ttc, side="right")
        return (self.n_intervals + 1 - n_edges_at_or_below).astype(np.int64)

    def state_of_tta(self, tta_s: ArrayLike) -> NDArray[np.int64]:
        """State of each TTA value (seconds, <= 0)."""
        return self.state_of_ttc(-np.asarray(tta_s, dtype=np.float64))


def _conflict_state_for_threshold(
    threshold_s: float, *, detect_s: float, deadline_s: float, n_intervals: int
) -> int:
    """The state whose interval holds TTA = -threshold: ceil((detect - threshold) / sigma)."""
    if not (math.isfinite(threshold_s) and deadline_s <= threshold_s < detect_s):
        raise InvalidParameterError(
            "conflict_threshold_s",
            threshold_s,
            f"must lie in [deadline_s, detect_s) = [{deadline_s}, {detect_s})",
        )
    with localcontext() as ctx:
        ctx.prec = 50
        detect = _decimal(detect_s)
        width = (detect - _decimal(deadline_s)) / n_intervals
        position = (detect - _decimal(threshold_s)) / width
        return int(position.to_integral_value(rounding=ROUND_CEILING))
