"""Car-following telemetry and its time-to-collision (eq. 1; docs/model.md, section 1).

A trip's frames are columns of equal length (SI units). The TTC comes from one of three sources,
chosen by which column is present:

* positions: gap = x_lead_m - x_follow_m - length_m (eq. 1), where `length_m` is the length
  between the two reference points: the leader's length when positions are front bumpers;
* `gap_m`: the bumper-to-bumper gap as measured;
* `ttc_s`: the TTC an AV's forward-collision warning reports, taken as is.

For positions and gaps, closing = v_follow_mps - v_lead_mps and TTC = gap / closing when
closing > 0, else +inf (not approaching, both stopped). A missing leader is NaN in the lead
columns (null in JSON) and gives +inf; a gap <= 0 with a leader present is contact, TTC = 0,
the crash state. TTA = -TTC. (Elsewhere "TTA" sometimes means time-to-arrival; here it is
always the paper's time-to-accident.)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from models._kernels import counting_pass
from models.errors import InvalidTelemetryError

TTCSource = Literal["positions", "gap", "ttc"]

_SOURCE_CODES: dict[TTCSource, int] = {
    "positions": counting_pass.SOURCE_POSITIONS,
    "gap": counting_pass.SOURCE_GAP,
    "ttc": counting_pass.SOURCE_TTC,
}
#: A trip's telemetry columns, as `Telemetry.from_columns` takes them (`t_s` first).
TELEMETRY_COLUMNS = (
    "t_s",
    "x_follow_m",
    "v_follow_mps",
    "x_lead_m",
    "v_lead_mps",
    "length_m",
    "gap_m",
    "ttc_s",
)
#: The column whose presence picks each TTC source.
SOURCE_COLUMN: dict[TTCSource, str] = {"positions": "x_lead_m", "gap": "gap_m", "ttc": "ttc_s"}
#: The columns each TTC source needs.
SOURCE_COLUMNS: dict[TTCSource, tuple[str, ...]] = {
    "positions": ("x_follow_m", "v_follow_mps", "x_lead_m", "v_lead_mps", "length_m"),
    "gap": ("gap_m", "v_follow_mps", "v_lead_mps"),
    "ttc": ("ttc_s",),
}
_EMPTY = np.empty(0, dtype=np.float64)
_EMPTY.flags.writeable = False


def _readonly(values: NDArray[Any]) -> NDArray[Any]:
    """A read-only view: the caller's array keeps its flags, and every array the compiled
    pass gets is of one kind (numba compiles a variant per writable/read-only pattern)."""
    view = values.view()
    view.flags.writeable = False
    return view


def _column(name: str, values: ArrayLike | None, n: int) -> NDArray[np.float64]:
    if values is None:
        return _EMPTY
    try:
        column = np.ascontiguousarray(values, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidTelemetryError(name, None, "must be an array of numbers") from exc
    if column.ndim != 1:
        raise InvalidTelemetryError(name, None, "must be one-dimensional")
    if column.shape[0] != n:
        raise InvalidTelemetryError(name, None, f"has {column.shape[0]} values but t_s has {n}")
    return _readonly(column)


@dataclass(frozen=True, slots=True)
class Telemetry:
    """The frames of one trip as float64 columns; unused columns are empty arrays.

    Build it with `Telemetry.from_columns`, which picks the TTC source and checks shapes.
    Values are checked frame by frame in the counting pass, which names the first bad frame.
    The columns are read-only views of the arrays given.
    """

    source: TTCSource
    t_s: NDArray[np.float64]
    x_follow_m: NDArray[np.float64]
    v_follow_mps: NDArray[np.float64]
    x_lead_m: NDArray[np.float64]
    v_lead_mps: NDArray[np.float64]
    length_m: NDArray[np.float64]
    gap_m: NDArray[np.float64]
    ttc_s: NDArray[np.float64]

    @classmethod
    def from_columns(
        cls,
        t_s: ArrayLike,
        *,
        x_follow_m: ArrayLike | None = None,
        v_follow_mps: ArrayLike | None = None,
        x_lead_m: ArrayLike | None = None,
        v_lead_mps: ArrayLike | None = None,
        length_m: ArrayLike | None = None,
        gap_m: ArrayLike | None = None,
        ttc_s: ArrayLike | None = None,
    ) -> Telemetry:
        """Columns of one trip; exactly one of `x_lead_m`, `gap_m`, `ttc_s` sets the source."""
        t = np.ascontiguousarray(t_s, dtype=np.float64)
        if t.ndim != 1:
            raise InvalidTelemetryError("t_s", None, "must be one-dimensional")
        n = t.shape[0]
        supplied = {
            "x_follow_m": x_follow_m,
            "v_follow_mps": v_follow_mps,
            "x_lead_m": x_lead_m,
            "v_lead_mps": v_lead_mps,
            "length_m": length_m,
            "gap_m": gap_m,
            "ttc_s": ttc_s,
        }
        given = [
            (source, column)
            for source, column in SOURCE_COLUMN.items()
            if supplied[column] is not None
        ]
        if len(given) != 1:
            raise InvalidTelemetryError(
                given[1][1] if len(given) > 1 else "x_lead_m",
                None,
                "give exactly one TTC source: positions (x_lead_m with x_follow_m, v_follow_mps, "
                "v_lead_mps, length_m), gap_m (with v_follow_mps, v_lead_mps) or ttc_s"
                + (f"; got {', '.join(column for _, column in given)}" if given else ""),
            )
        source = given[0][0]
        for name in SOURCE_COLUMNS[source]:
            if supplied[name] is None:
                raise InvalidTelemetryError(name, None, f"is required with the {source} source")
        used = {name: _column(name, supplied[name], n) for name in SOURCE_COLUMNS[source]}
        return cls(
            source=source,
            t_s=_readonly(t),
            x_follow_m=used.get("x_follow_m", _EMPTY),
            v_follow_mps=used.get("v_follow_mps", _EMPTY),
            x_lead_m=used.get("x_lead_m", _EMPTY),
            v_lead_mps=used.get("v_lead_mps", _EMPTY),
            length_m=used.get("length_m", _EMPTY),
            gap_m=used.get("gap_m", _EMPTY),
            ttc_s=used.get("ttc_s", _EMPTY),
        )

    @property
    def n_frames(self) -> int:
        """Number of frames."""
        return int(self.t_s.shape[0])

    @property
    def source_code(self) -> int:
        """The source as the counting kernel knows it."""
        return _SOURCE_CODES[self.source]


def time_to_collision(
    *,
    x_follow_m: ArrayLike | None = None,
    v_follow_mps: ArrayLike | None = None,
    x_lead_m: ArrayLike | None = None,
    v_lead_mps: ArrayLike | None = None,
    length_m: ArrayLike | None = None,
    gap_m: ArrayLike | None = None,
) -> NDArray[np.float64]:
    """TTC in seconds of each frame, eq. 1, vectorised; +inf when not approaching.

    Give positions (x_follow_m, x_lead_m, length_m) or gap_m, and both speeds. NaN in the lead
    columns means no leader (+inf); gap <= 0 with a leader is contact (0). Values are not
    validated here; `models.counting.count_trip` checks every frame.
    """
    if gap_m is None:
        if x_follow_m is None or x_lead_m is None or length_m is None:
            raise InvalidTelemetryError(
                "gap_m", None, "give gap_m or x_follow_m, x_lead_m, length_m"
            )
        gap = (
            np.asarray(x_lead_m, dtype=np.float64)
            - np.asarray(x_follow_m, dtype=np.float64)
            - np.asarray(length_m, dtype=np.float64)
        )
    else:
        gap = np.asarray(gap_m, dtype=np.float64)
    if v_follow_mps is None or v_lead_mps is None:
        raise InvalidTelemetryError("v_lead_mps", None, "both speeds are needed")
    closing = np.asarray(v_follow_mps, dtype=np.float64) - np.asarray(v_lead_mps, dtype=np.float64)
    no_leader = np.isnan(gap)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ttc = np.where(closing > 0.0, gap / closing, np.inf)
    ttc = np.where(gap <= 0.0, 0.0, ttc)
    return np.where(no_leader, np.inf, ttc)


def time_to_accident(ttc_s: ArrayLike) -> NDArray[np.float64]:
    """TTA = -TTC, in [-inf, 0]."""
    return -np.asarray(ttc_s, dtype=np.float64)
