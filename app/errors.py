"""Service errors and their RFC 9457 problem responses, mapped in one table.

Services raise these (or the model's errors) with no HTTP in them; `install_handlers` turns
each into `application/problem+json` with the offending fields named.
"""

from __future__ import annotations

import errno
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.responses import Response

from models import ConfigMismatchError, InvalidParameterError, InvalidTelemetryError
from models.errors import rebuilt_error

log = logging.getLogger("riskpricing")

PROBLEM_MEDIA_TYPE = "application/problem+json"
PROBLEM_BASE = "https://riskpricing.dev/problems/"


@dataclass(frozen=True)
class FieldIssue:
    """One offending field: dotted path, optional frame index, what is wrong."""

    field: str
    detail: str
    index: int | None = None

    def as_json(self) -> dict[str, Any]:
        parts = [p for p in self.field.replace("[", ".").replace("]", "").split(".") if p]
        if self.index is not None:
            parts.append(str(self.index))
        return {
            "field": self.field,
            "pointer": "/" + "/".join(parts),
            "detail": self.detail,
            "index": self.index,
        }


class ServiceError(Exception):
    """Base of the service's errors; each pickles with all its fields (`cpu_pool` sends them
    from another process)."""

    def __init__(self, detail: str, issues: list[FieldIssue] | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.issues = issues or []

    def __reduce__(self) -> tuple[Any, ...]:
        return rebuilt_error, (type(self), self.args, self.__dict__)


class InvalidInputError(ServiceError):
    """A request that is well-formed but wrong (422)."""


class NotFoundError(ServiceError):
    """No such resource for this tenant (404)."""


class ConflictError(ServiceError):
    """The request contradicts what is stored (409)."""


class UnauthenticatedError(ServiceError):
    """No or an unknown API key (401)."""


class LimitExceededError(ServiceError):
    """A size the request chose is over one of the service's stated limits: 422 for a size
    inside a body (frames, rows, D, vehicles), 413 for the body itself
    (`PayloadTooLargeError`). The problem names the `field` and the `limit`, so that a client
    can tell which setting refused it (docs/service.md lists them all)."""

    def __init__(self, field: str, limit: int | float, detail: str) -> None:
        super().__init__(detail, [FieldIssue(field, f"must be at most {limit}")])
        self.field = field
        self.limit = limit


class PayloadTooLargeError(LimitExceededError):
    """The body exceeds its configured limit in bytes (413)."""

    def __init__(self, detail: str, *, limit: int, field: str = "body") -> None:
        super().__init__(field, limit, detail)


class QueueFullError(LimitExceededError):
    """A tenant's queue of batch uploads is at one of its limits (429, with Retry-After): the
    upload is refused, and one is taken again once some of the tenant's jobs have finished."""

    retry_after_s = 60


class InsufficientStorageError(ServiceError):
    """The service has no room to store the request (507); nothing was stored."""


@contextmanager
def full_disk_is_insufficient_storage(detail: str) -> Iterator[None]:
    """Turn a full disk or quota (ENOSPC, EDQUOT) inside into `InsufficientStorageError`
    (`detail`, a 507); any other OSError goes on as it is."""
    try:
        yield
    except OSError as exc:
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            raise InsufficientStorageError(detail) from exc
        raise


class UnsupportedMediaTypeError(ServiceError):
    """A body in a format the endpoint does not read (415)."""


class NotPriceableError(ServiceError):
    """The profile cannot produce a premium as asked (422)."""


# kind -> (status, slug, title)
_PROBLEMS: dict[type[Exception], tuple[int, str, str]] = {
    InvalidInputError: (422, "invalid-input", "The request is invalid"),
    NotFoundError: (404, "not-found", "Not found"),
    ConflictError: (409, "conflict", "Conflict with stored data"),
    UnauthenticatedError: (401, "unauthenticated", "Missing or unknown API key"),
    PayloadTooLargeError: (413, "limit-exceeded", "Request body too large"),
    QueueFullError: (429, "limit-exceeded", "The tenant's batch queue is full"),
    LimitExceededError: (422, "limit-exceeded", "A size is over the service's limit"),
    NotPriceableError: (422, "not-priceable", "The profile cannot be priced as asked"),
    UnsupportedMediaTypeError: (415, "unsupported-media-type", "Unsupported media type"),
    InsufficientStorageError: (507, "insufficient-storage", "No room to store the request"),
    InvalidParameterError: (422, "invalid-parameter", "A model parameter is out of its domain"),
    InvalidTelemetryError: (422, "invalid-telemetry", "Telemetry the model cannot use"),
    ConfigMismatchError: (409, "config-mismatch", "Counts under another state space"),
    RequestValidationError: (422, "validation-error", "The request does not match its schema"),
}


def unreadable_body(reason: str) -> RequestValidationError:
    """The error for a body its route cannot read as its format: not JSON (or JSON sent under
    another Content-Type), not UTF-8, a multipart form that does not parse or has more fields
    or files than the route takes. Every route answers it alike, whoever noticed (the route,
    FastAPI or Starlette): the 422 `validation-error` problem naming the field `body`."""
    return RequestValidationError(
        [{"type": "body_unreadable", "loc": ("body",), "msg": reason, "input": None}]
    )


def problem_response(
    request: Request,
    status: int,
    slug: str,
    title: str,
    detail: str,
    issues: list[FieldIssue] | None = None,
    headers: dict[str, str] | None = None,
    extensions: dict[str, Any] | None = None,
) -> Response:
    """A problem+json response; `extensions` are RFC 9457 extension members."""
    import orjson

    body = {
        "type": PROBLEM_BASE + slug,
        "title": title,
        "status": status,
        "detail": detail,
        "instance": request.url.path,
        "errors": [issue.as_json() for issue in issues or []],
        **(extensions or {}),
    }
    return Response(
        orjson.dumps(body), status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers
    )


def _issues_of(exc: Exception) -> list[FieldIssue]:
    if isinstance(exc, ServiceError):
        return exc.issues
    if isinstance(exc, InvalidTelemetryError):
        return [FieldIssue(exc.field, exc.reason, exc.index)]
    if isinstance(exc, InvalidParameterError):
        return [FieldIssue(exc.field, exc.reason)]
    if isinstance(exc, RequestValidationError):
        issues = []
        for error in exc.errors():
            location = [str(part) for part in error.get("loc", ()) if part != "body"]
            field = ".".join(location) or "body"
            if error.get("type") == "json_invalid":
                field = "body"  # its location is a character offset, not a field
            issues.append(FieldIssue(field, str(error.get("msg", "invalid"))))
        return issues
    return []


def _detail_of(exc: Exception) -> str:
    if isinstance(exc, ServiceError):
        return exc.detail
    if isinstance(exc, RequestValidationError):
        issues = _issues_of(exc)
        first = issues[0] if issues else None
        more = f" (and {len(issues) - 1} more)" if len(issues) > 1 else ""
        return f"{first.field}: {first.detail}{more}" if first else "invalid request"
    return str(exc)


async def _handle(request: Request, exc: Exception) -> Response:
    for kind, (status, slug, title) in _PROBLEMS.items():
        if isinstance(exc, kind):
            headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
            if isinstance(exc, QueueFullError):
                headers = {"Retry-After": str(exc.retry_after_s)}
            extensions = (
                {"field": exc.field, "limit": exc.limit}
                if isinstance(exc, LimitExceededError)
                else None
            )
            return problem_response(
                request, status, slug, title, _detail_of(exc), _issues_of(exc), headers, extensions
            )
    raise exc  # pragma: no cover - only mapped kinds are registered


async def _handle_http(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 400:
        # FastAPI's and Starlette's own answer to a body they cannot parse: FastAPI's "There
        # was an error parsing the body" (a declared JSON body that is not UTF-8, say) and
        # Starlette's MultiPartException (a form that does not parse, too many fields or
        # files). Nothing in the service raises a 400 itself; it is the unreadable body.
        reason = str(exc.detail)
        cause = exc.__cause__ or exc.__context__
        if cause is not None and str(cause) and str(cause) not in reason:
            reason = f"{reason} ({cause})"
        return await _handle(request, unreadable_body(reason))
    slug = {404: "not-found", 405: "method-not-allowed"}.get(exc.status_code, "http-error")
    return problem_response(
        request,
        exc.status_code,
        slug,
        str(exc.detail),
        str(exc.detail),
        headers=dict(exc.headers) if exc.headers else None,
    )


async def _handle_unexpected(request: Request, exc: Exception) -> Response:
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return problem_response(
        request,
        500,
        "internal-error",
        "Internal error",
        "the service failed to answer; nothing was stored",
    )


async def _handle_disconnect(request: Request, exc: Exception) -> Response:
    """The client went away while its body was read: no one hears the answer, and it is no
    error of the service's. (The body limit ends a body too long this way, after its 413.)"""
    log.info("client disconnected during %s %s", request.method, request.url.path)
    return problem_response(
        request, 400, "client-disconnected", "Client disconnected", "the request was not read"
    )


def install_handlers(app: FastAPI) -> None:
    """Register the problem handlers on `app` (an unexpected error is a problem+json 500)."""
    for kind in _PROBLEMS:
        app.add_exception_handler(kind, _handle)
    app.add_exception_handler(ClientDisconnect, _handle_disconnect)
    app.add_exception_handler(StarletteHTTPException, _handle_http)
    app.add_exception_handler(Exception, _handle_unexpected)
