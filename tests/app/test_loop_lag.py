"""No accepted request holds a worker's event loop: the heaviest ones run while the loop is
watched from inside (`app.loop_lag`, a 10 ms sleeper: never held by 50 ms) and from outside
(`/healthz` polled against the one worker by a process of its own: every answer within
100 ms), on SQLite and PostgreSQL.

One worker, so that a blocked loop shows: with two, the other would answer the probe. Both
figures are judged net of the time the loop's thread (and the probe's) waited for a core, as
Linux counts it: on a loaded two-core machine that wait alone made the loop 100 to 400 ms late
while its thread used 20 ms of CPU in any 100 ms, and it is not the request's doing. The raw
figures are reported beside them.

`LOOP_LAG_TABLE` maps every operation of the OpenAPI document to the heaviest requests it
accepts, or to what bounds it where a request chooses no size of its work; a test fails when an
operation is missing. The suite sends the table's requests at `SUITE` sizes, each above the
size that moves its work off the loop, to one service per database; `LARGEST` sends the
largest the limits accept (a long check: minutes). A request whose watch goes over a bound is
sent again, up to three times, made anew each time where the service would have memoised its
work: a loop that its request holds is held every time, while the noise of a loaded machine
is not (the worst of the attempts is reported).
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import orjson
import pytest
from sqlalchemy import select

from app.db.engine import make_engine, make_session_factory, make_write_engine
from app.db.tables import Calibration
from app.main import create_app
from app.services.resource_ids import new_id
from app.services.tenants import create_tenant
from tests.app.conftest import TenantKey
from tests.app.service_process import ServiceProcess
from tests.app.test_quotes import QUOTE
from tests.app.test_state_counts import SPARSE

#: The service's promise (docs/service.md): the loop is never late by more, and /healthz
#: answers within its bound throughout.
LOOP_LAG_BOUND_MS = 50.0
HEALTHZ_BOUND_S = 0.100
#: How many times a request over a bound is sent before it fails.
ATTEMPTS = 3


#: The probe, run in a process of its own (in the test's, it would wait for the GIL of the
#: thread that sends the heavy request): it polls /healthz every 20 ms and, for each line it
#: reads, prints its slowest answer since the last, raw and net of the time the service's loop
#: thread and its own waited for a core meanwhile (Linux's schedstat, as `app.loop_lag` keeps
#: the loop's lateness). It says "ready" after its first answer.
PROBE = """
import json, queue, sys, threading, time
import httpx

url, loop_thread = sys.argv[1], sys.argv[2]

def waited(path):
    try:
        with open(path) as stats:
            return int(stats.read().split()[1]) / 1e9
    except OSError:
        return 0.0

def core_waits():
    return waited(f"/proc/{loop_thread}/task/{loop_thread}/schedstat") + waited(
        "/proc/thread-self/schedstat"
    )

asked = queue.Queue()
threading.Thread(target=lambda: [asked.put(line) for line in sys.stdin], daemon=True).start()
slowest = slowest_net = 0.0
answers = 0
print_ready = True
with httpx.Client(base_url=url, timeout=10) as client:
    while True:
        waits, started = core_waits(), time.perf_counter()
        try:
            assert client.get("/healthz").status_code == 200
        except httpx.TimeoutException:
            pass  # as slow as its timeout
        took = time.perf_counter() - started
        slowest = max(slowest, took)
        slowest_net = max(slowest_net, took - (core_waits() - waits))
        answers += 1
        if print_ready:
            print("ready", flush=True)
            print_ready = False
        try:
            asked.get(timeout=0.02)
        except queue.Empty:
            continue
        seen = {"answers": answers, "slowest_s": slowest, "slowest_net_s": slowest_net}
        print(json.dumps(seen), flush=True)
        slowest = slowest_net = 0.0
        answers = 0
"""


@dataclass(frozen=True)
class Probed:
    """What the probe saw since it was last asked."""

    answers: int
    slowest_s: float
    slowest_net_s: float


class HealthProbe:
    """`PROBE` against the service while inside (entered once it has had its first answer)."""

    def __init__(self, service: ServiceProcess) -> None:
        assert service.process is not None
        self.command = [sys.executable, "-c", PROBE, service.url, str(service.process.pid)]

    def __enter__(self) -> HealthProbe:
        self._process = subprocess.Popen(
            self.command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        assert self._readline() == "ready"
        return self

    def __exit__(self, *_: object) -> None:
        self._process.kill()
        self._process.communicate(timeout=30)  # and its pipes closed

    def take(self) -> Probed:
        """What it saw since it was last asked, and start again."""
        assert self._process.stdin is not None
        self._process.stdin.write("\n")
        self._process.stdin.flush()
        return Probed(**json.loads(self._readline()))

    def _readline(self) -> str:
        assert self._process.stdout is not None
        return self._process.stdout.readline().strip()


def worst_loop_lag(client: httpx.Client) -> tuple[float, float]:
    """The worker's worst lateness since the last read (ms), and its worst held part (net of
    the time its thread waited for a core: `app.loop_lag`)."""
    worst = client.get("/_test/loop-lag").json()
    return worst["worst_lag_ms"], worst["worst_held_ms"]


@dataclass(frozen=True)
class Sizes:
    """What the table's requests carry."""

    trip_frames: int
    state_count_entries: int
    claim_rows: int
    fleet_vehicles: int
    """The tenant's vehicles when its fleet prior is fitted: the batch's and the named ones."""
    padded_body_bytes: int
    page_items: int
    """Quotes and profile versions stored for a page of them."""


#: Above each size that moves work off the loop (RISKPRICING_INLINE_BODY_BYTES: 1 MiB), and
#: small enough for the suite (pages of fewer items: a page is read in a thread an item at a
#: time, so that the loop's lateness does not grow with their number, only the time).
SUITE = Sizes(
    trip_frames=200_000,
    state_count_entries=60_000,
    claim_rows=30_000,
    fleet_vehicles=40,
    padded_body_bytes=2 * 1024 * 1024,
    page_items=20,
)
#: The largest the limits accept (bodies of RISKPRICING_MAX_BODY_BYTES, 64 MiB, at most;
#: pages of 200; the most vehicles a fleet prior is fitted over during its request,
#: RISKPRICING_PRIOR_SYNC_MAX_VEHICLES).
LARGEST = Sizes(
    trip_frames=2_000_000,
    state_count_entries=1_900_000,
    claim_rows=1_000_000,
    fleet_vehicles=2_000,
    padded_body_bytes=60 * 1024 * 1024,
    page_items=200,
)

#: The tenant's state space: the largest D a tenant may have (RISKPRICING_MAX_INTERVALS).
HEAVY_SPACE = {"frame_period_s": 0.01, "n_intervals": 32}
#: A manual prior at the shapes that cost its posterior's quadrature most (each at an end of
#: the accepted [0.1, 10^6]): its rule refines to the most nodes it may take.
EXTREME_PRIOR = {
    "source": "manual",
    "gamma": {"a": 0.1, "b": 0.1},
    "theta": {"a": 0.1, "b": 1e6},
    "p3": {"a": 1e6, "b": 0.1},
    "p0": {"a": 0.1, "b": 0.1},
    "activate": True,
}
#: The most traffic items a quote takes, each at its own density.
TRAFFIC = [{"share": 0.01, "density_veh_per_km": 5.0 + 9.5 * index} for index in range(100)]


@dataclass
class Scenario:
    """One service and one tenant whose data the table's requests build up, in order."""

    service: ServiceProcess
    database_url: str
    sizes: Sizes
    tenant: TenantKey
    http: httpx.Client
    found: dict[str, str] = field(default_factory=dict)
    """Ids an earlier request made, for a later one."""
    attempt: int = 0
    """How many times the request being watched was sent before (a request whose work the
    service memoises is made anew for each: see `Heavy.fresh`)."""

    @property
    def headers(self) -> dict[str, str]:
        return {**self.tenant.headers, "Content-Type": "application/json"}

    def post(self, path: str, body: Any, **headers: str) -> httpx.Response:
        content = body if isinstance(body, bytes) else orjson.dumps(body)
        return self.http.post(path, content=content, headers={**self.headers, **headers})

    def get(self, path: str) -> httpx.Response:
        return self.http.get(path, headers=self.headers)


Send = Callable[[Scenario], httpx.Response]


@dataclass(frozen=True)
class Heavy:
    """The heaviest request of its kind an operation accepts, sent while the loop is watched.
    `setup` runs once before it, `fresh` before each time it is sent (neither watched): what
    the service memoises (a posterior's figures, a profile's credibility) is then new each
    time, so that a request sent again is as heavy as the first."""

    what: str
    send: Send
    status: int
    setup: Callable[[Scenario], None] | None = None
    fresh: Callable[[Scenario], None] | None = None


@dataclass(frozen=True)
class Bounded:
    """An operation whose work no request chooses the size of: what bounds it."""

    bound: str


def padded(body: dict[str, Any], size: int) -> bytes:
    """`body` as JSON padded with whitespace to `size` bytes: as heavy to parse as any body
    of that size, and still the request it was."""
    text = orjson.dumps(body)
    return text[:-1] + b" " * max(0, size - len(text)) + b"}"


def columns_trip(trip_id: str, n_frames: int) -> dict[str, Any]:
    """A trip of `n_frames` columnar frames at the tenant's 10 ms, conflicts in every state,
    its per-frame densities over the whole range (0 to 1,000 veh/km by the 0.5 bin: 2,001
    density keys)."""
    return {
        "trip_id": trip_id,
        "frames": {
            "t_s": [index / 100 for index in range(n_frames)],
            "ttc_s": [
                None if index % 7 == 0 else 0.3 + (index % 60) / 10 for index in range(n_frames)
            ],
            "density_veh_per_km": [(index % 2001) / 2 for index in range(n_frames)],
        },
    }


#: The vehicles the table's other requests make, beside the batch's.
NAMED_VEHICLES = ("HEAVY", "THIN", "WARM")


def fleet_log(n_vehicles: int) -> bytes:
    """A CSV trip log of two short trips for each of `n_vehicles` vehicles."""
    lines = ["vehicle_id,trip_id,t_s,ttc_s,density_veh_per_km"]
    for vehicle in range(n_vehicles):
        for trip in range(2):
            for index in range(60):
                ttc = (
                    ""
                    if (index + vehicle) % 5 == 0
                    else f"{0.4 + ((index * 7 + vehicle) % 45) / 10:.2f}"
                )
                lines.append(
                    f"fleet-{vehicle},trip-{trip},{index / 100:.2f},{ttc},{10 + 20 * trip}"
                )
    return ("\n".join(lines) + "\n").encode()


def claims_csv(scenario: Scenario) -> bytes:
    """Claim rows over the fleet's vehicles (and as many unknown ones), a year each."""
    lines = ["vehicle_id,period_start,period_end,exposure_trips,claim_count,claim_amounts"]
    n_fleet = scenario.sizes.fleet_vehicles - len(NAMED_VEHICLES)
    for index in range(scenario.sizes.claim_rows):
        vehicle = f"fleet-{index % n_fleet}" if index % 2 == 0 else f"unknown-{index}"
        claims = index % 3 == 0
        amounts = f'"[{1000 + index % 5000}.0]"' if claims else ""
        lines.append(f"{vehicle},2025-01-01,2025-12-31,{500 + index % 900},{int(claims)},{amounts}")
    return ("\n".join(lines) + "\n").encode()


def post_batch_and_wait(scenario: Scenario) -> httpx.Response:
    made = scenario.http.post(
        "/v1/batches",
        content=fleet_log(scenario.sizes.fleet_vehicles - len(NAMED_VEHICLES)),
        headers={**scenario.tenant.headers, "Content-Type": "text/csv"},
    )
    assert made.status_code == 202, made.text
    job_id = made.json()["job_id"]
    deadline = time.monotonic() + 300
    while True:
        job = scenario.get(f"/v1/batches/{job_id}")
        if job.json()["status"] in ("succeeded", "failed") or time.monotonic() > deadline:
            return job
        time.sleep(0.2)


def copies_of_the_calibration(scenario: Scenario) -> None:
    """The tenant's calibration stored 199 times more: a page of 200, the most a page holds
    (stored as copies: 200 fits would take minutes)."""
    engine = make_write_engine(make_engine(scenario.database_url))
    try:
        with make_session_factory(engine).begin() as session:
            made = session.scalar(
                select(Calibration).where(
                    Calibration.calibration_id == scenario.found["calibration_id"]
                )
            )
            assert made is not None
            for version in range(made.version + 1, made.version + 200):
                calibration_id = new_id("cal_")
                session.add(
                    Calibration(
                        calibration_id=calibration_id,
                        tenant_id=made.tenant_id,
                        version=version,
                        active=False,
                        prior_pk=made.prior_pk,
                        created_at=made.created_at,
                        body={**made.body, "calibration_id": calibration_id, "version": version},
                    )
                )
    finally:
        engine.dispose()


def thin_vehicle(scenario: Scenario) -> None:
    """A vehicle of four short trips at two densities: its p0 has a density model, and its
    posterior is near the prior's."""
    for index, density in enumerate((10, 10, 60, 60)):
        trip = {
            "trip_id": f"thin-{index}",
            "density_veh_per_km": density,
            "frames": {
                "t_s": [k / 100 for k in range(40)],
                "ttc_s": [None if k % 3 else 2.5 for k in range(40)],
            },
        }
        assert scenario.post("/v1/vehicles/THIN/trips", trip).status_code == 201


def quote(scenario: Scenario, **changes: Any) -> httpx.Response:
    return scenario.post(
        "/v1/quotes", {**QUOTE, "vehicle_id": "THIN", "traffic": TRAFFIC, **changes}
    )


def more_quotes(scenario: Scenario) -> None:
    """More quotes of the thin vehicle's 100 traffic items, to a page of `page_items`."""
    for index in range(scenario.sizes.page_items - 1):
        made = quote(scenario, exposure={"trips_per_year": 1000 + index})
        assert made.status_code == 201, made.text


def new_version(scenario: Scenario, vehicle_id: str) -> None:
    """A new version of the vehicle's profile (one more free-driving frame counted)."""
    counts = {
        "config": HEAVY_SPACE,
        "transitions": [{"from": 0, "to": 0, "count": 1}],
        "upload_id": secrets.token_hex(8),
    }
    assert scenario.post(f"/v1/vehicles/{vehicle_id}/state-counts", counts).status_code == 201


def versions_of_the_thin_vehicle(scenario: Scenario) -> None:
    """The thin vehicle's profile made `page_items` times more: a page of them."""
    for _ in range(scenario.sizes.page_items):
        new_version(scenario, "THIN")


def another_extreme_prior(scenario: Scenario) -> None:
    """The extreme prior made anew (its p0 a little less extreme each time), and active: every
    profile's credibility under it is new."""
    prior = {**EXTREME_PRIOR, "p0": {"a": 0.1, "b": 0.1 + scenario.attempt / 1000}}
    assert scenario.post("/v1/priors", prior).status_code == 201


def made(key: str, send: Send) -> Send:
    """`send`, keeping the id its answer names under `key` for later requests."""

    def keep(scenario: Scenario) -> httpx.Response:
        answer = send(scenario)
        if answer.is_success:
            scenario.found[key] = answer.json()[key]
        return answer

    return keep


ONE_ROW = "one row of fixed size"

#: Every operation -> its heaviest accepted requests (sent in this order: later ones use what
#: earlier ones made), or what bounds it.
LOOP_LAG_TABLE: dict[str, tuple[Heavy, ...] | Bounded] = {
    "healthz": Bounded("no input: answers from the process alone"),
    "readyz": Bounded("no input: one database round trip"),
    "read_tenant": Bounded(ONE_ROW),
    "update_tenant": (
        Heavy(
            "a patch padded to the body size",
            lambda s: s.http.patch(
                "/v1/tenant",
                content=padded({"model_family": "paper"}, s.sizes.padded_body_bytes),
                headers=s.headers,
            ),
            200,
        ),
    ),
    "solve_model": (
        Heavy(
            "D = 400 (RISKPRICING_MAX_SOLVE_INTERVALS): the dense 403 x 403 matrix answered",
            lambda s: s.post(
                "/v1/model/solve",
                {
                    "config": {"frame_period_s": 0.001, "n_intervals": 400},
                    "alpha": 0.02,
                    "beta": 0.34,
                    "p0": 0.9,
                    "p3": 0.01,
                },
            ),
            200,
        ),
        Heavy(
            "a solve padded to the body size",
            lambda s: s.post(
                "/v1/model/solve",
                padded(
                    {"alpha": 0.02, "beta": 0.34, "p0": 0.9, "p3": 0.01}, s.sizes.padded_body_bytes
                ),
            ),
            200,
        ),
    ),
    "post_state_counts": (
        Heavy(
            "sparse entries of a D = 32 vehicle",
            lambda s: s.post(
                "/v1/vehicles/HEAVY/state-counts",
                {
                    **SPARSE,
                    "config": HEAVY_SPACE,
                    "transitions": SPARSE["transitions"]
                    * (s.sizes.state_count_entries // len(SPARSE["transitions"])),
                    "upload_id": secrets.token_hex(8),
                },
            ),
            201,
        ),
    ),
    "post_trip": (
        Heavy(
            "columnar frames with per-frame densities over 0 to 1,000 veh/km (2,001 density keys)",
            lambda s: s.post(
                "/v1/vehicles/HEAVY/trips",
                columns_trip(secrets.token_hex(8), s.sizes.trip_frames),
            ),
            201,
        ),
        Heavy(
            "three frames to that vehicle (D = 32, 2,001 density keys): its refit",
            lambda s: s.post(
                "/v1/vehicles/HEAVY/trips",
                {
                    "trip_id": secrets.token_hex(8),
                    "frames": {"t_s": [0, 0.01, 0.02], "ttc_s": [None, 2.0, 1.0]},
                },
            ),
            201,
        ),
    ),
    "create_batch": (
        Heavy(
            "a trip log of the fleet's vehicles, two trips each, until its job has ended",
            post_batch_and_wait,
            200,
        ),
    ),
    "read_batch": Bounded("one job row; its error report holds at most 1,000 entries"),
    "create_prior": (
        Heavy(
            "a fleet prior over the fleet's vehicles (fitted during the request up to "
            "RISKPRICING_PRIOR_SYNC_MAX_VEHICLES, a job beyond)",
            made("prior_id", lambda s: s.post("/v1/priors", {"source": "fleet", "activate": True})),
            201,
        ),
        Heavy(
            "a manual prior at the extreme accepted shapes, padded to the body size",
            made(
                "prior_id",
                lambda s: s.post("/v1/priors", padded(EXTREME_PRIOR, s.sizes.padded_body_bytes)),
            ),
            201,
        ),
    ),
    "read_prior_job": Bounded("one row: a fleet prior job's status, and its prior once fitted"),
    "list_priors": Bounded(
        "a page of at most 200 priors, each of fixed size (four Betas, two strengths)"
    ),
    "read_active_prior": Bounded(ONE_ROW),
    "read_prior": Bounded(ONE_ROW),
    "activate_prior": Bounded(ONE_ROW),
    "deactivate_prior": Bounded(ONE_ROW),
    "create_calibration": (
        Heavy(
            "claim rows as CSV over the fleet's vehicles and as many unknown ones, on the "
            "extreme prior",
            made(
                "calibration_id",
                lambda s: s.http.post(
                    "/v1/calibrations?currency=EUR",
                    content=claims_csv(s),
                    headers={**s.tenant.headers, "Content-Type": "text/csv"},
                ),
            ),
            201,
        ),
    ),
    "list_calibrations": (
        Heavy(
            "a page of 200 calibrations (stored copies of the one above)",
            lambda s: s.get("/v1/calibrations?limit=200"),
            200,
            setup=copies_of_the_calibration,
        ),
    ),
    "read_calibration": Bounded("one row: its lists of vehicles hold at most 100 each"),
    "read_portfolio": Bounded(
        "counts, sums and one sort computed by the database, in a thread: an answer of a few "
        "rows whatever the book"
    ),
    "activate_calibration": Bounded(ONE_ROW),
    "create_quote": (
        Heavy(
            "100 traffic items at their own densities, a thin vehicle with a density model of p0, "
            "on the extreme prior's posterior, cold",
            made("quote_id", quote),
            201,
            setup=thin_vehicle,
        ),
        Heavy(
            "a quote padded to the body size",
            lambda s: s.post(
                "/v1/quotes", padded({**QUOTE, "vehicle_id": "THIN"}, s.sizes.padded_body_bytes)
            ),
            201,
        ),
    ),
    "read_quote": Bounded("one row: a quote of at most 100 traffic items"),
    "list_vehicle_quotes": (
        Heavy(
            "a page of quotes of 100 traffic items each",
            lambda s: s.get(f"/v1/vehicles/THIN/quotes?limit={s.sizes.page_items}"),
            200,
            setup=more_quotes,
        ),
    ),
    "read_profile": (
        Heavy(
            "the thin vehicle's profile with its credibility on the extreme prior",
            lambda s: s.get("/v1/vehicles/THIN/profile"),
            200,
            fresh=lambda s: new_version(s, "THIN"),
        ),
    ),
    "list_profiles": (
        Heavy(
            "a page of versions of the thin vehicle's profile, each with its credibility",
            lambda s: s.get(f"/v1/vehicles/THIN/profiles?limit={s.sizes.page_items}"),
            200,
            setup=versions_of_the_thin_vehicle,
            fresh=another_extreme_prior,
        ),
    ),
    "read_fit": (
        Heavy(
            "the D = 32 vehicle's fit, with the drift of its trips",
            lambda s: s.get("/v1/vehicles/HEAVY/fit"),
            200,
            fresh=lambda s: new_version(s, "HEAVY"),
        ),
    ),
}


def test_the_table_covers_every_operation() -> None:
    """A route added later without a row fails here."""
    document = create_app().openapi()
    operations = {
        operation["operationId"]
        for item in document["paths"].values()
        for operation in item.values()
    }
    assert sorted(LOOP_LAG_TABLE) == sorted(operations)


@dataclass(frozen=True)
class Seen:
    """One watch of a request: the loop's worst lateness and the slowest /healthz answer, raw
    and net of the time the threads waited for a core (ms)."""

    late_ms: float
    held_ms: float
    healthz_ms: float
    healthz_net_ms: float

    @property
    def within(self) -> bool:
        """The request held the loop less than its bound, and /healthz answered within its."""
        return self.held_ms < LOOP_LAG_BOUND_MS and self.healthz_net_ms < HEALTHZ_BOUND_S * 1000

    def worst(self, other: Seen) -> Seen:
        return Seen(
            max(self.late_ms, other.late_ms),
            max(self.held_ms, other.held_ms),
            max(self.healthz_ms, other.healthz_ms),
            max(self.healthz_net_ms, other.healthz_net_ms),
        )


@dataclass(frozen=True)
class Watched:
    """What the watch of one request saw: the worst of its attempts, and whether the last kept
    within the bounds."""

    operation: str
    heavy: Heavy
    worst: Seen
    attempts: int
    took_s: float
    within: bool

    def __str__(self) -> str:
        seen = self.worst
        return (
            f"{self.operation}: {self.heavy.what}: loop held {seen.held_ms:.0f} ms (late by "
            f"{seen.late_ms:.0f}), /healthz {seen.healthz_net_ms:.0f} ms (took "
            f"{seen.healthz_ms:.0f}); {self.attempts} sent, {self.took_s:.1f} s"
        )


def watch(
    scenario: Scenario, probe: HealthProbe, operation: str, heavy: Heavy, *, attempts: int
) -> Watched:
    """Send `heavy` while the loop is watched: again while a bound is missed, at most
    `attempts` times; the worst of what was seen."""
    worst = Seen(0.0, 0.0, 0.0, 0.0)
    took = 0.0
    for attempt in range(attempts):
        scenario.attempt = attempt
        if heavy.fresh is not None:
            heavy.fresh(scenario)
        worst_loop_lag(scenario.http)  # what came before does not count
        probe.take()
        started = time.perf_counter()
        answer = heavy.send(scenario)
        took = max(took, time.perf_counter() - started)
        late_ms, held_ms = worst_loop_lag(scenario.http)
        probed = probe.take()
        assert answer.status_code == heavy.status, (operation, answer.text[:2000])
        assert probed.answers > 0
        seen = Seen(late_ms, held_ms, 1000 * probed.slowest_s, 1000 * probed.slowest_net_s)
        worst = worst.worst(seen)
        if seen.within:
            break
    return Watched(operation, heavy, worst, attempt + 1, took, seen.within)


def run_table(database_url: str, tmp_path: Path, sizes: Sizes, *, attempts: int) -> list[Watched]:
    """Every heavy request of the table, in order, against one service; what each did."""
    service = ServiceProcess(database_url, tmp_path / "batches", expose_loop_lag="true")
    service.start()
    try:
        engine = make_write_engine(make_engine(database_url))
        try:
            with make_session_factory(engine).begin() as session:
                _, key = create_tenant(
                    session, f"heavy-{secrets.token_hex(6)}", state_space=HEAVY_SPACE
                )
        finally:
            engine.dispose()
        with httpx.Client(base_url=service.url, timeout=600) as http, HealthProbe(service) as probe:
            scenario = Scenario(service, database_url, sizes, TenantKey("heavy", key), http)
            # A worker's first trip compiles the route's SQL statements once (tens of ms).
            warm = {"trip_id": "warm-up", "frames": {"t_s": [0, 0.01], "ttc_s": [None, 2.0]}}
            assert scenario.post("/v1/vehicles/WARM/trips", warm).status_code == 201
            watched = []
            for operation, entry in LOOP_LAG_TABLE.items():
                if isinstance(entry, Bounded):
                    continue
                for heavy in entry:
                    if heavy.setup is not None:
                        heavy.setup(scenario)
                    watched.append(watch(scenario, probe, operation, heavy, attempts=attempts))
                    print(watched[-1])
    finally:
        service.terminate()
    return watched


def over_the_bounds(watched: list[Watched]) -> list[str]:
    """The requests that held the loop."""
    return [str(seen) for seen in watched if not seen.within]


def test_no_route_holds_the_loop(database_url: str, tmp_path: Path) -> None:
    assert over_the_bounds(run_table(database_url, tmp_path, SUITE, attempts=ATTEMPTS)) == []


@pytest.mark.long
def test_no_route_holds_the_loop_with_the_largest_requests(
    database_url: str, tmp_path: Path
) -> None:
    assert over_the_bounds(run_table(database_url, tmp_path, LARGEST, attempts=ATTEMPTS)) == []
