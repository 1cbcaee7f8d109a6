"""Batch uploads of trip logs."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header, Path, Query, Request
from starlette.datastructures import UploadFile
from starlette.responses import Response
from starlette.types import Message, Receive

from app.api.deps import IdempotencyKeyDep, SettingsDep, TenantDep
from app.api.problems import PROBLEMS
from app.api.unit_of_work import unit_of_work
from app.config import Settings
from app.errors import (
    FieldIssue,
    InvalidInputError,
    PayloadTooLargeError,
    UnsupportedMediaTypeError,
    full_disk_is_insufficient_storage,
)
from app.responses import json_response
from app.schemas.batches import FORMATS, SUFFIXES, BatchJobOut
from app.services import job_queue, uploads
from app.services.tenants import TenantRef

router = APIRouter(prefix="/v1/batches", tags=["batches"])

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "A trip log: columns vehicle_id, trip_id, t_s, x_follow_m, "
        "v_follow_mps, x_lead_m, v_lead_mps, length_m (lead fields empty without a leader), "
        "optional gap_m, ttc_s, density_veh_per_km; a trip's rows in time order, trips may "
        "interleave. Send `Content-Encoding: gzip` for a gzip-compressed CSV or NDJSON file.",
        "content": {
            **{media: {"schema": {"type": "string", "format": "binary"}} for media in FORMATS},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "properties": {"file": {"type": "string", "format": "binary"}},
                    "required": ["file"],
                }
            },
        },
    }
}


@router.post(
    "",
    operation_id="create_batch",
    response_model=BatchJobOut,
    status_code=202,
    responses={
        200: {"model": BatchJobOut, "description": "Known Idempotency-Key: that job."},
        415: {"description": "Not CSV, NDJSON or Parquet."},
        **PROBLEMS,
        429: {
            **PROBLEMS[413],
            "description": "The tenant's queue is full (`field` queued_uploads or queued_bytes, "
            "with its `limit`): nothing was stored; retry after Retry-After, once some of its "
            "jobs have finished.",
        },
        507: {
            **PROBLEMS[413],
            "description": "No room in the batch directory: nothing was stored, retry later.",
        },
    },
    openapi_extra=UPLOAD_BODY,
)
async def create_batch(
    request: Request,
    tenant: TenantDep,
    settings: SettingsDep,
    content_type: Annotated[
        str, Header(description="text/csv, application/x-ndjson or application/vnd.apache.parquet.")
    ],
    content_encoding: Annotated[str | None, Header(description="gzip, or none.")] = None,
    idempotency_key: IdempotencyKeyDep = None,
    strict: Annotated[bool, Query(description="Fail the whole file on one bad row.")] = False,
) -> Response:
    """Store a trip log durably and queue it for ingestion; poll the job for progress."""
    media = content_type.split(";")[0].strip().lower()
    if media == "multipart/form-data":
        return await _create_from_form(request, tenant, settings, idempotency_key, strict)
    if media not in FORMATS:
        raise UnsupportedMediaTypeError(
            f"Content-Type {media!r}: send one of {', '.join(FORMATS)}",
            [FieldIssue("Content-Type", "not a trip-log format")],
        )
    encoding = (content_encoding or "identity").strip().lower()
    if encoding not in ("identity", "gzip"):
        raise UnsupportedMediaTypeError(
            f"Content-Encoding {encoding!r}: send gzip or none",
            [FieldIssue("Content-Encoding", "only gzip")],
        )
    room = _room(request, tenant, settings, idempotency_key)
    length = request.headers.get("content-length", "")
    if room is not None and length.isdigit() and int(length) > room:
        raise job_queue.queue_full_of_bytes(settings)  # before any byte is read
    upload = await uploads.store_upload(_within(request.stream(), room, settings), settings)
    return _queue(
        request,
        tenant,
        settings,
        upload,
        FORMATS[media],
        encoding == "gzip",
        strict,
        idempotency_key,
    )


def _room(
    request: Request, tenant: TenantRef, settings: Settings, idempotency_key: str | None
) -> int | None:
    """The bytes the tenant's queue has room for (`job_queue.upload_room`), or a 429 now."""
    with unit_of_work(request) as session:
        return job_queue.upload_room(session, tenant, settings, idempotency_key)


async def _within(
    chunks: AsyncIterator[bytes], room: int | None, settings: Settings
) -> AsyncIterator[bytes]:
    """`chunks`, refused (429) once they are more than `room` bytes: the partial upload is
    deleted, as any upload cut off is."""
    seen = 0
    async for chunk in chunks:
        seen += len(chunk)
        if room is not None and seen > room:
            raise job_queue.queue_full_of_bytes(settings)
        yield chunk


def _queue(
    request: Request,
    tenant: TenantRef,
    settings: Settings,
    upload: uploads.StoredUpload,
    file_format: str,
    compressed: bool,
    strict: bool,
    idempotency_key: str | None,
) -> Response:
    """Queue the stored upload's job; the upload is let go of (to `uploads.sweep`, should the
    job not have been committed) in any case."""
    try:
        with unit_of_work(request, write=True) as session:
            job, created = job_queue.create_job(
                session,
                tenant,
                upload,
                settings,
                file_format=file_format,
                compressed=compressed,
                strict=strict,
                idempotency_key=idempotency_key,
            )
    finally:
        upload.release()
    if created:
        request.app.state.batch_queued.set()  # this process's worker starts it at once
    return json_response(job, 202 if created else 200, {"Location": f"/v1/batches/{job.job_id}"})


async def _create_from_form(
    request: Request,
    tenant: TenantRef,
    settings: Settings,
    idempotency_key: str | None,
    strict: bool,
) -> Response:
    """multipart/form-data with a `file` field, as `curl -F file=@log.csv` sends.

    The multipart parser spools the part to a temporary file (never memory beyond 1 MiB);
    it is then streamed into the batch directory like a raw upload.
    """
    room = _room(request, tenant, settings, idempotency_key)
    # The batch route is exempt from the body limit of the others; the form's own parts are
    # spooled to temporary files, so the upload's limit holds while the form is read.
    limited = Request(request.scope, _limited(request.receive, settings.max_batch_bytes))
    with full_disk_is_insufficient_storage(
        "no room to spool the multipart upload: nothing was stored; retry later"
    ):
        form = await limited.form(max_files=1, max_fields=4)
    try:
        part = form.get("file")
        if not isinstance(part, UploadFile):
            raise InvalidInputError(
                "file: a multipart upload needs a `file` field", [FieldIssue("file", "required")]
            )
        name = (part.filename or "").lower()
        compressed = name.endswith(".gz")
        stem = name.removesuffix(".gz")
        part_media = (part.content_type or "").split(";")[0].strip().lower()
        file_format = FORMATS.get(part_media) or next(
            (fmt for suffix, fmt in SUFFIXES.items() if stem.endswith(suffix)), None
        )
        if file_format is None:
            raise UnsupportedMediaTypeError(
                f"file: {part.filename!r} is not CSV, NDJSON or Parquet (by type or name)",
                [FieldIssue("file", "not a trip-log format")],
            )

        async def chunks() -> AsyncIterator[bytes]:
            while chunk := await part.read(1 << 20):
                yield chunk

        upload = await uploads.store_upload(_within(chunks(), room, settings), settings)
    finally:
        await form.close()  # and its spooled parts
    return _queue(
        request, tenant, settings, upload, file_format, compressed, strict, idempotency_key
    )


def _limited(receive: Receive, max_bytes: int) -> Receive:
    """`receive`, refusing a body of more than `max_bytes` (413)."""
    seen = 0

    async def limited() -> Message:
        nonlocal seen
        message = await receive()
        if message["type"] == "http.request":
            seen += len(message.get("body", b""))
            if seen > max_bytes:
                raise PayloadTooLargeError(f"the upload exceeds {max_bytes} bytes", limit=max_bytes)
        return message

    return limited


@router.get("/{job_id}", operation_id="read_batch", response_model=BatchJobOut, responses=PROBLEMS)
async def read_batch(
    job_id: Annotated[str, Path(pattern=job_queue.JOB_ID_PATTERN, description="The job's id.")],
    request: Request,
    tenant: TenantDep,
) -> BatchJobOut:
    """A batch job: status, progress and error report."""
    with unit_of_work(request) as session:
        return job_queue.read_job(session, tenant, job_id)
