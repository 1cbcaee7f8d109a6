"""Batch uploads of trip logs."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Path, Query, Request
from starlette.responses import Response

from app.api.deps import ApiKeyDep, SettingsDep, json_response, unit_of_work
from app.api.problems import PROBLEMS
from app.errors import FieldIssue, UnsupportedMediaTypeError
from app.schemas.batches import BatchJobOut
from app.services import batches

router = APIRouter(prefix="/v1/batches", tags=["batches"])

UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "A trip log: columns vehicle_id, trip_id, t_s, x_follow_m, "
        "v_follow_mps, x_lead_m, v_lead_mps, length_m (lead fields empty without a leader), "
        "optional gap_m, ttc_s, density_veh_per_km; a trip's rows in time order, trips may "
        "interleave. Send `Content-Encoding: gzip` for a gzip-compressed CSV or NDJSON file.",
        "content": {
            media: {"schema": {"type": "string", "format": "binary"}} for media in batches.FORMATS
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
    },
    openapi_extra=UPLOAD_BODY,
)
async def create_batch(
    request: Request,
    key: ApiKeyDep,
    settings: SettingsDep,
    content_type: Annotated[
        str, Header(description="text/csv, application/x-ndjson or application/vnd.apache.parquet.")
    ],
    content_encoding: Annotated[str | None, Header(description="gzip, or none.")] = None,
    idempotency_key: Annotated[
        str | None,
        Header(
            alias="Idempotency-Key",
            max_length=255,
            description="The same key and file return the same job.",
        ),
    ] = None,
    strict: Annotated[bool, Query(description="Fail the whole file on one bad row.")] = False,
) -> Response:
    """Store a trip log durably and queue it for ingestion; poll the job for progress."""
    media = content_type.split(";")[0].strip().lower()
    if media not in batches.FORMATS:
        raise UnsupportedMediaTypeError(
            f"Content-Type {media!r}: send one of {', '.join(batches.FORMATS)}",
            [FieldIssue("Content-Type", "not a trip-log format")],
        )
    encoding = (content_encoding or "identity").strip().lower()
    if encoding not in ("identity", "gzip"):
        raise UnsupportedMediaTypeError(
            f"Content-Encoding {encoding!r}: send gzip or none",
            [FieldIssue("Content-Encoding", "only gzip")],
        )
    with unit_of_work(request, key):
        pass  # authenticate before anything is written to disk
    upload = await batches.store_upload(request.stream(), settings)
    with unit_of_work(request, key, write=True) as (session, tenant):
        job, created = batches.create_job(
            session,
            tenant,
            upload,
            file_format=batches.FORMATS[media],
            compressed=encoding == "gzip",
            strict=strict,
            idempotency_key=idempotency_key,
        )
    return json_response(job, 202 if created else 200, {"Location": f"/v1/batches/{job.job_id}"})


@router.get("/{job_id}", operation_id="read_batch", response_model=BatchJobOut, responses=PROBLEMS)
async def read_batch(
    job_id: Annotated[str, Path(max_length=40, description="The job's id.")],
    request: Request,
    key: ApiKeyDep,
) -> BatchJobOut:
    """A batch job: status, progress and error report."""
    with unit_of_work(request, key) as (session, tenant):
        return batches.read_job(session, tenant, job_id)
