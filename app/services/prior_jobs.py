"""A fleet prior over more vehicles than a request fits (`prior_sync_max_vehicles`) is a job of
the batch queue, of kind "fleet_prior" (docs/service.md, "Priors, calibrations and the quote's
basis").

POST /v1/priors queues it (`queue_job`, a 202) and a batch worker runs it (`run`, called by
`services.batches.process_job` under the job's lease), taking its turn with the tenants'
uploads; the client polls `read_job` until it has ended, then reads the prior it made. The
worker reads the fleet in a read transaction (on SQLite the write lock is not held while it
fits), fits it in its own thread (`priors.fit_fleet`), then stores the prior and ends the job
in one write transaction: a job whose worker dies has stored nothing and runs again. A fleet
that cannot give a prior fails the job with the reason. A tenant has one such job queued or
running at most: another fleet prior while it is is a 409 naming it (it would fit the same
fleet).
"""

from __future__ import annotations

import hashlib

import orjson
from sqlalchemy.orm import Session, sessionmaker

from app.config import Settings
from app.db import batch_jobs, repositories
from app.db import priors as fleet
from app.db.tables import FLEET_PRIOR, BatchJob
from app.errors import ConflictError, FieldIssue, InvalidInputError, NotFoundError
from app.schemas.priors import PriorJobOut, PriorRequest
from app.services import job_queue, priors
from app.services.job_queue import Claim, JobRun
from app.services.resource_ids import id_pattern, new_id
from app.services.tenants import TenantRef

#: What a fleet prior's job id is: "pj_" and 32 lowercase hex digits.
PRIOR_JOB_ID_PATTERN = id_pattern("pj_")


def job_out(job: BatchJob) -> PriorJobOut:
    failed = job.status == "failed" and job.errors
    return PriorJobOut(
        job_id=job.job_id,
        status=job.status,
        vehicles=int(job.progress.get("vehicles", 0)),
        prior_id=job.progress.get("prior_id"),
        error=str(job.errors[-1]["reason"]) if failed else None,
        attempts=job.attempts,
        created_at=job.created_at,
        started_at=job.started_at,
        finished_at=job.finished_at,
    )


def queue_job(
    session: Session, tenant: TenantRef, request: PriorRequest, vehicles: int
) -> PriorJobOut:
    """Queue the fitting of the tenant's fleet prior as `request` asks (its `vehicles` now);
    a 409 while another of the tenant's is queued or running."""
    batch_jobs.lock_tenant_queue(session, tenant.id)
    live = batch_jobs.live_prior_job(session, tenant.id)
    if live is not None:
        raise ConflictError(
            f"a fleet prior of this tenant is being fitted already (job {live.job_id}): "
            f"poll GET /v1/priors/jobs/{live.job_id}",
            [FieldIssue("source", f"a fleet prior is being fitted: {live.job_id}")],
        )
    body = request.model_dump(mode="json", exclude_none=True)
    job = BatchJob(
        job_id=new_id("pj_"),
        tenant_id=tenant.id,
        kind=FLEET_PRIOR,
        request=body,
        status="queued",
        file_format="",
        compressed=False,
        strict=False,
        path="",
        size_bytes=0,
        content_sha256=hashlib.sha256(orjson.dumps(body)).hexdigest(),
        attempts=0,
        failures=0,
        progress={"vehicles": vehicles},
        errors=[],
    )
    session.add(job)
    session.flush()
    return job_out(job)


def read_job(session: Session, tenant: TenantRef, job_id: str) -> PriorJobOut:
    """A fleet prior's job of this tenant."""
    job = batch_jobs.get_job(session, tenant.id, job_id, kind=FLEET_PRIOR)
    if job is None:
        raise NotFoundError(f"prior job {job_id!r} not found")
    return job_out(job)


def run(
    read_sessions: sessionmaker[Session],
    sessions: sessionmaker[Session],
    claim: Claim,
    settings: Settings,
) -> None:
    """Fit and store the claimed job's prior, and end the job."""
    with sessions.begin() as session:
        job = job_queue.owned(session, claim)
        tenant = TenantRef.of(repositories.get_tenant(session, job.tenant_id))
        request = PriorRequest.model_validate(job.request)
        progress = dict(job.progress)
    with read_sessions.begin() as session:
        rows = fleet.fleet_texts(session, tenant.id)
    try:
        fitted = priors.fit_fleet(rows, priors.fleet_space(tenant, settings), request.min_vehicles)
    except InvalidInputError as error:
        report = [{"field": "source", "reason": error.detail}]
        job_queue.finish(sessions, claim, JobRun(progress, report), failed=True)
        return
    with sessions.begin() as session:
        job = job_queue.owned(session, claim)
        prior = priors.create_prior(session, tenant, request, settings, fitted)
        job_queue.end(job, JobRun({**progress, "prior_id": prior.prior_id}), failed=False)
