"""Domain errors of the risk model.

They carry no HTTP: the service maps them to problem responses in one table. Each names the
offending field (and, for telemetry, the frame index) so that a caller can fix its input.
"""

from __future__ import annotations

from decimal import Decimal
from typing import Any


def rebuilt_error(kind: type[Exception], args: tuple[Any, ...], state: dict[str, Any]) -> Exception:
    """An error made again from its class, its args and its attributes, without calling its
    constructor: how an error whose constructor takes other arguments than its `args` is
    unpickled whole (one raised in another process, say)."""
    error = kind.__new__(kind)
    Exception.__init__(error, *args)
    error.__dict__.update(state)
    return error


class ModelError(ValueError):
    """Base class of every error raised by `models`; each pickles with all its fields."""

    def __reduce__(self) -> tuple[Any, ...]:
        return rebuilt_error, (type(self), self.args, self.__dict__)


class InvalidParameterError(ModelError):
    """A configuration value or a model parameter is out of its domain."""

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")


class InvalidTelemetryError(ModelError):
    """A telemetry column holds a value the model cannot use."""

    def __init__(self, field: str, index: int | None, reason: str) -> None:
        self.field = field
        self.index = index
        self.reason = reason
        where = f"{field}[{index}]" if index is not None else field
        super().__init__(f"{where}: {reason}")


class ConfigMismatchError(ModelError):
    """Two sets of counts were made under different state spaces and cannot be added."""


class StateSpaceTooLargeError(ModelError):
    """A config's number of intervals D is over the caller's limit.

    Raised where D is computed, from the settings alone, before anything of size D exists.
    `field` is the setting that made D large (`n_intervals`, `sigma_s`, or `detect_s` when the
    default sigma spans a wide detect - deadline); `n_intervals` is D exactly (an integer
    that may be far beyond any float) and `limit` the largest D the caller accepts.
    """

    def __init__(self, field: str, n_intervals: int, limit: int) -> None:
        self.field = field
        self.n_intervals = n_intervals
        self.limit = limit
        shown = f"{n_intervals:,}" if n_intervals < 10**15 else f"{Decimal(n_intervals):.3e}"
        super().__init__(f"{field}: D = {shown} intervals, more than the limit of {limit:,}")
