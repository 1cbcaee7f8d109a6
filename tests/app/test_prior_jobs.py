"""A fleet prior over many vehicles is a job: up to `prior_sync_max_vehicles` the request fits it
in its worker's CPU process (201); over it, a 202 with a job of the batch queue, whose prior is
the one the request would have made."""

from __future__ import annotations

import time
from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from app.services.batches import process_job
from app.services.cpu_pool import CpuPool
from app.services.job_queue import claim_job
from models import fit_fleet_prior
from tests.app.conftest import Sessions, TenantKey
from tests.app.test_batch_faults import fail_other_jobs
from tests.app.test_priors import fleet_counts, post_fleet


@pytest.fixture
def small_sync(settings: Settings, client: TestClient) -> Settings:
    """A request fits the prior of ten vehicles at most."""
    return settings.model_copy(update={"prior_sync_max_vehicles": 10})


def assert_is_the_fit_of(prior: dict[str, Any], fleet: list[Any], min_units: int = 20) -> None:
    expected = fit_fleet_prior(fleet, min_units=min_units)
    for part in ("gamma", "theta", "p3", "p0"):
        assert prior[part]["a"] == pytest.approx(expected.prior.part(part).a, rel=1e-12)
        assert prior[part]["b"] == pytest.approx(expected.prior.part(part).b, rel=1e-12)
        assert prior["n_vehicles"][part] == expected.fits[part].n_units


def run_queued(sessions: Sessions, settings: Settings) -> None:
    """Run the queued jobs as a worker does (a fleet prior's reads its fleet in a read
    session)."""
    read, write = sessions
    while (claim := claim_job(read, write, settings)) is not None:
        process_job(write, claim, settings, read_sessions=read)


def test_a_fleet_over_the_limit_is_a_job_whose_prior_is_the_one_a_request_makes(
    small_sync: Settings, sessions: Sessions, tenant: TenantKey, other_tenant: TenantKey
) -> None:
    fleet = fleet_counts(24, seed=7)
    with TestClient(create_app(small_sync), raise_server_exceptions=False) as http:
        post_fleet(http, tenant, fleet)
        asked = {"source": "fleet", "activate": True}
        keyed = {**tenant.headers, "Idempotency-Key": "fit-1"}
        queued = http.post("/v1/priors", json=asked, headers=keyed)
        assert queued.status_code == 202, queued.text
        job = queued.json()
        assert queued.headers["location"] == f"/v1/priors/jobs/{job['job_id']}"
        assert (job["status"], job["vehicles"], job["prior_id"], job["error"]) == (
            "queued",
            24,
            None,
            None,
        )
        replayed = http.post("/v1/priors", json=asked, headers=keyed)
        assert (replayed.status_code, replayed.json()["job_id"]) == (202, job["job_id"])
        again = http.post("/v1/priors", json=asked, headers=tenant.headers)
        assert again.status_code == 409, again.text  # one fleet prior's job at a time
        assert again.json()["errors"][0]["field"] == "source"
        assert job["job_id"] in again.json()["detail"]
        path = f"/v1/priors/jobs/{job['job_id']}"
        assert http.get(path, headers=other_tenant.headers).status_code == 404

        fail_other_jobs(sessions[1], job["job_id"])
        run_queued(sessions, small_sync)
        done = http.get(path, headers=tenant.headers).json()
        assert (done["status"], done["attempts"], done["error"]) == ("succeeded", 1, None)
        prior = http.get(f"/v1/priors/{done['prior_id']}", headers=tenant.headers).json()
        assert_is_the_fit_of(prior, fleet)
        assert prior["active"] is True
        active = http.get("/v1/priors/active", headers=tenant.headers).json()
        assert active["prior_id"] == done["prior_id"]


def test_a_job_whose_fleet_cannot_give_a_prior_fails_with_the_reason(
    small_sync: Settings, sessions: Sessions, tenant: TenantKey
) -> None:
    with TestClient(create_app(small_sync), raise_server_exceptions=False) as http:
        post_fleet(http, tenant, fleet_counts(12, seed=9))
        job = http.post(
            "/v1/priors", json={"source": "fleet", "min_vehicles": 20}, headers=tenant.headers
        ).json()
        fail_other_jobs(sessions[1], job["job_id"])
        run_queued(sessions, small_sync)
        done = http.get(f"/v1/priors/jobs/{job['job_id']}", headers=tenant.headers).json()
        assert (done["status"], done["prior_id"]) == ("failed", None)
        assert "the fleet cannot give a prior for gamma" in done["error"]
        assert http.get("/v1/priors", headers=tenant.headers).json()["items"] == []


def test_the_batch_worker_runs_a_fleet_prior_job(
    small_sync: Settings, sessions: Sessions, tenant: TenantKey
) -> None:
    fleet = fleet_counts(12, seed=11)
    fail_other_jobs(sessions[1])
    working = small_sync.model_copy(update={"run_batch_worker": True, "batch_poll_s": 0.05})
    with TestClient(create_app(working), raise_server_exceptions=False) as http:
        post_fleet(http, tenant, fleet)
        job = http.post(
            "/v1/priors", json={"source": "fleet", "min_vehicles": 5}, headers=tenant.headers
        ).json()
        for _ in range(400):
            done = http.get(f"/v1/priors/jobs/{job['job_id']}", headers=tenant.headers).json()
            if done["status"] in ("succeeded", "failed"):
                break
            time.sleep(0.05)
        assert done["status"] == "succeeded", done
        prior = http.get(f"/v1/priors/{done['prior_id']}", headers=tenant.headers).json()
        assert_is_the_fit_of(prior, fleet, min_units=5)


def test_a_fleet_within_the_limit_is_fitted_in_the_workers_cpu_process(
    client: TestClient, tenant: TenantKey, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ten vehicles (the limit is 2,000): a 201 at once, fitted by the CPU process."""
    fitted: list[str] = []
    real_call = CpuPool.call

    async def recording(self: CpuPool, fn: Any, *args: Any, **kwargs: Any) -> Any:
        fitted.append(fn.__name__)
        return await real_call(self, fn, *args, **kwargs)

    monkeypatch.setattr(CpuPool, "call", recording)
    fleet = fleet_counts(10, seed=7)
    post_fleet(client, tenant, fleet)
    made = client.post(
        "/v1/priors", json={"source": "fleet", "min_vehicles": 5}, headers=tenant.headers
    )
    assert made.status_code == 201, made.text
    assert fitted == ["fit_fleet"]
    assert_is_the_fit_of(made.json(), fleet, min_units=5)
