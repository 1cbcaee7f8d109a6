"""The ASGI application: `app.main:app`, built by `create_app()`."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import logging
import sys
import threading
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from app.api import (
    batches,
    calibrations,
    health,
    model,
    portfolio,
    priors,
    quotes,
    tenant,
    vehicles,
)
from app.api.docs import install_docs
from app.body_limits import BodyLimits
from app.config import Settings, get_settings
from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.migrate import upgrade_to_head
from app.db.wal_checkpoints import WalCheckpointer
from app.errors import install_handlers
from app.exit_deadline import ExitDeadline
from app.loop_lag import LoopLagMonitor
from app.schemas.calibrations import CalibrationRequest
from app.schemas.priors import PriorRequest
from app.schemas.quotes import QuoteRequest
from app.schemas.solve import SolveRequest
from app.schemas.tenants import TenantPatch
from app.schemas.trips import StateCountsRequest, TripRequest
from app.services import memo
from app.services.cpu_pool import CpuPool
from app.services.idempotency import prune_expired_forever
from app.services.quote_commits import QuoteCommits
from app.services.tenants import KeyCache, bootstrap_first_tenant
from app.version import SERVICE_VERSION
from app.worker import run_batch_worker
from models import MODEL_VERSION, warm_up

log = logging.getLogger("riskpricing")

DESCRIPTION = """\
Usage-based car-insurance pricing from car-following telemetry: the TTA Markov chain of
Yu, *Risk Measurement, Risk Entropy, and Autonomous Driving Risk Modeling*.

Post trips (or aggregated transition counts) for a vehicle; the service fits the error
probability alpha, the delay probability beta, the free-driving probability p0(k) and the
trip-end probability p3, solves the accident probability per trip h(0) and the expected time
to an accident g(0), and prices quotes from them. Every `/v1` call needs an API key
(`Authorization: Bearer <key>`); errors are RFC 9457 problem documents.

`info.version` is the service's release; `info.x-model-version` is the version of the
mathematics, which every profile and quote records as `model_version`.
"""


#: How long a stopping service waits for its batch worker to give its job back.
_WORKER_GRACE_S = 10.0


#: Tracked allocations (net of deallocations) between young collections: CPython's default is
#: 700.
YOUNG_COLLECTION_THRESHOLD = 10_000


def tune_collector() -> None:
    """Make the garbage collector's full passes short and rare.

    What start-up made (modules, compiled kernels) lives as long as the process, so it is
    frozen out of the full passes, which scanned it all and set the quotes' p99 (110 ms before,
    39 ms after). What a path imports later is frozen after it too (`app.lazy_imports`).

    What the caches hold (posteriors, profiles) is scanned by each full pass: 44,000 objects
    for 1,000 vehicles' posteriors, 27 ms a pass. A full pass comes once enough objects have
    outlived two young collections, and most that do are only those of the requests in flight
    when a young collection runs. Measured in process, 4,400 warm quotes with a prior and a
    calibration beside 4,400 no-op requests a run, in two blocks of four runs per setting,
    alternating: at CPython's 700, 370 young collections and 2 to 5 full passes a run (33 to
    148 ms, 2% to 6% of the time); at 10,000, after the first run, none at all (the requests'
    allocations are freed as they finish and never reach it); 2,530 to 3,010 quotes/s against
    1,780 to 2,920. The price is that garbage in reference cycles is found later: what dies
    young after at most 10,000 allocations, what was promoted first only at the older
    generations' passes, which under load now seldom run.
    """
    gc.freeze()
    _, middle, old = gc.get_threshold()
    gc.set_threshold(YOUNG_COLLECTION_THRESHOLD, middle, old)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service. Start-up migrates the database and creates the first tenant if needed."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        if settings.migrate_on_start:
            upgrade_to_head(settings.database_url)
        # Load the compiled kernels now, so that the first trip, batch or quote does not wait
        # for them (what only batches or calibrations need waits for their first: app.lazy_imports).
        await asyncio.to_thread(warm_up)
        tune_collector()
        engine = make_engine(
            settings.database_url,
            sqlite_busy_timeout_s=settings.sqlite_busy_timeout_s,
            background_checkpoints=True,
        )
        app.state.engine = engine
        app.state.sessions = make_session_factory(engine)
        app.state.write_sessions = make_session_factory(make_write_engine(engine))
        app.state.key_cache = KeyCache(settings.auth_cache_ttl_s)
        memo.set_budget(int(settings.cache_mb * memo.MIB))
        app.state.batch_queued = asyncio.Event()
        app.state.loop_lag = LoopLagMonitor()
        app.state.loop_lag.start()
        app.state.cpu_pool = CpuPool(
            processes=settings.cpu_processes, inline_bytes=settings.inline_body_bytes
        )
        app.state.quote_commits = QuoteCommits(app.state.write_sessions)
        configured = settings.bootstrap_api_key
        with app.state.write_sessions.begin() as session:
            # Every process of the service runs this; one creates the tenant (see there).
            key = bootstrap_first_tenant(
                session, configured.get_secret_value() if configured else None
            )
        # Started once nothing more of the start-up can fail, so that none leaves it running.
        checkpoints = app.state.wal_checkpoints = WalCheckpointer.for_engine(engine)
        if checkpoints is not None:
            checkpoints.start()
        stop, stopping = asyncio.Event(), threading.Event()
        worker = (
            asyncio.create_task(
                run_batch_worker(
                    app.state.sessions,
                    app.state.write_sessions,
                    settings,
                    app.state.batch_queued,
                    stop,
                    stopping,
                )
            )
            if settings.run_batch_worker
            else None
        )
        pruning = asyncio.create_task(
            prune_expired_forever(app.state.write_sessions, settings.idempotency_ttl_s)
        )
        exit_deadline = ExitDeadline(settings.shutdown_grace_s)
        exit_deadline.install()
        if key is not None:
            print(
                f"riskpricing: created tenant 'default'; its API key (shown only now):\n  {key}",
                file=sys.stderr,
                flush=True,
            )
        yield
        if worker is not None:
            # The running job gives itself back at its next save (within a chunk); one still
            # running after the grace period is left to its lease.
            stop.set()
            stopping.set()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(asyncio.shield(worker), _WORKER_GRACE_S)
        pruning.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await pruning
        await asyncio.to_thread(app.state.cpu_pool.close)
        await app.state.loop_lag.stop()
        if checkpoints is not None:
            await asyncio.to_thread(checkpoints.stop)
        engine.dispose()
        exit_deadline.uninstall()

    app = FastAPI(
        title="riskpricing",
        version=SERVICE_VERSION,
        summary="Risk priced from how a vehicle drives: the TTA Markov chain.",
        description=DESCRIPTION,
        lifespan=lifespan,
        # Paths are exact: `/v1/quotes/` (an empty id) is a 404, not a redirect to another
        # resource answering 405.
        redirect_slashes=False,
        # /docs and /redoc load their assets from the service, not from a CDN (app/api/docs.py).
        docs_url=None,
        redoc_url=None,
    )
    app.state.settings = settings
    install_handlers(app)
    # The hot route first: routes are matched in order.
    for router in (
        quotes.router,
        vehicles.router,
        priors.router,
        calibrations.router,
        portfolio.router,
        tenant.router,
        model.router,
        batches.router,
        health.router,
    ):
        app.include_router(router)
    install_docs(app)
    if settings.expose_loop_lag:
        app.include_router(health.loop_lag_router)
    app.add_middleware(
        BodyLimits,
        max_bytes=settings.max_body_bytes,
        in_flight_bytes=settings.max_body_bytes_in_flight,
        read_timeout_s=settings.body_read_timeout_s,
        streamed_path="/v1/batches",
    )

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title,
                version=app.version,
                summary=app.summary,
                description=app.description,
                routes=app.routes,
            )
            schema["info"]["x-model-version"] = MODEL_VERSION
            # JSON bodies are parsed by hand (for speed, and after the key); document them as
            # components.
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for body_model in (
                TripRequest,
                QuoteRequest,
                SolveRequest,
                StateCountsRequest,
                PriorRequest,
                CalibrationRequest,
                TenantPatch,
            ):
                body = body_model.model_json_schema(
                    ref_template="#/components/schemas/{model}", mode="validation"
                )
                for name, definition in body.pop("$defs", {}).items():
                    components.setdefault(name, definition)
                components[body_model.__name__] = body
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
    return app


app = create_app()
