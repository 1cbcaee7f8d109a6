"""Model errors re-raised as errors of the request fields they came from."""

from __future__ import annotations

from types import TracebackType

from app.errors import FieldIssue, InvalidInputError
from models import InvalidParameterError, InvalidTelemetryError


class fields_under:  # noqa: N801 - a context manager, named as one
    """Re-raise model errors as InvalidInputError whose field sits under `prefix` of the request.

    A class rather than a generator-based context manager: quotes enter several per request
    (docs/service.md, Concurrency and performance)."""

    __slots__ = ("prefix",)

    def __init__(self, prefix: str) -> None:
        self.prefix = prefix

    def __enter__(self) -> None:
        return None

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        prefix = self.prefix
        if isinstance(exc, InvalidTelemetryError):
            field = f"{prefix}.{exc.field}" if prefix else exc.field
            raise InvalidInputError(
                f"{field}[{exc.index}]: {exc.reason}"
                if exc.index is not None
                else f"{field}: {exc.reason}",
                [FieldIssue(field, exc.reason, exc.index)],
            ) from exc
        if isinstance(exc, InvalidParameterError):
            field = f"{prefix}.{exc.field}" if prefix else exc.field
            raise InvalidInputError(
                f"{field} = {exc.value!r}: {exc.reason}", [FieldIssue(field, exc.reason)]
            ) from exc
