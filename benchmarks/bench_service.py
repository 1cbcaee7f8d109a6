"""Load benchmark of the service on one uvicorn worker (SQLite, a fresh database).

    python -m benchmarks.bench_service [--duration 10] [--connections 32] [--trips 10]

Needs wrk (Debian: `apt-get install wrk`). Reports, in one run:

* quotes per second and p50/p99 latency of POST /v1/quotes, beside a no-op FastAPI endpoint
  in the same process (both with wrk, one thread, the same connection count): for one
  vehicle, and spread round-robin over a fleet of `--fleet` vehicles;
* the same two quote runs again with an active fleet prior and calibration (docs/model.md,
  sections 10 and 11), warm
  (each vehicle's posterior integrated once, then cached), against the no-op measured again
  just before them, and the cold rate: quotes of
  `--cold` vehicles never quoted before, each once (its posterior integrated and its band drawn
  on the request);
* frames per second of POST /v1/vehicles/{id}/trips with 100,000-frame columnar trips (sent
  one after another), beside what orjson plus numpy decoding of the same bodies does alone.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
import orjson

from benchmarks.synthetic import car_following_columns
from models import RiskChain, StateSpace, simulate_trips

KEY = "bench-key-0123456789abcdef0123456789"
QUOTE = {
    "vehicle_id": "bench-car",
    "currency": "EUR",
    "exposure": {"driving_hours_per_year": 400},
    "traffic": [{"share": 0.6, "density_veh_per_km": 15}, {"share": 0.4, "density_veh_per_km": 35}],
    "severity": {"mean": 4500, "cv": 1.2},
    "pricing": {"principle": "standard_deviation", "loading": 0.1, "expense_ratio": 0.25},
}


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def trip_bodies(n_trips: int, frames: int) -> list[bytes]:
    columns, starts = car_following_columns(n_trips * frames, n_trips, seed=1)
    bodies = []
    for i in range(n_trips):
        part = {name: values[starts[i] : starts[i + 1]] for name, values in columns.items()}
        frames_json = {
            name: [None if np.isnan(v) else float(v) for v in values]
            for name, values in part.items()
        }
        bodies.append(
            orjson.dumps(
                {"trip_id": f"bench-{i}", "density_veh_per_km": 20.0, "frames": frames_json}
            )
        )
    return bodies


def thin_fleet(n_vehicles: int, *, seed: int) -> list[list[list[int]]]:
    """Transition counts of vehicles whose alpha and beta differ, three trips each."""
    space = StateSpace.from_config()
    rng = np.random.default_rng(seed)
    fleet = []
    for index in range(n_vehicles):
        gamma, theta = rng.beta(6, 14), rng.beta(4, 6)
        chain = RiskChain.from_parameters(
            space, alpha=gamma * theta, beta=gamma * (1 - theta), p0=0.9, p3=0.02
        )
        fleet.append(simulate_trips(chain, 3, seed=seed * 10_000 + index).counts().matrix.tolist())
    return fleet


def claim_rows(http: httpx.Client, vehicle_ids: list[str], *, seed: int) -> list[dict[str, object]]:
    """A year of claims per vehicle, Poisson(0.5 x trips x h0) at its MLE h0."""
    rng = np.random.default_rng(seed)
    rows: list[dict[str, object]] = []
    for vehicle_id in vehicle_ids:
        h0 = http.get(f"/v1/vehicles/{vehicle_id}/profile").json()["h0"] or 0.0
        trips = float(rng.integers(200, 2000))
        claims = int(rng.poisson(0.5 * trips * h0))
        rows.append(
            {
                "vehicle_id": vehicle_id,
                "period_start": "2025-01-01",
                "period_end": "2025-12-31",
                "exposure_trips": trips,
                "claim_count": claims,
                "claim_amounts": [float(a) for a in rng.gamma(2.0, 2000.0, size=claims)],
            }
        )
    return rows


# The HTTP implementation `riskpricing serve` runs (app/cli.py).
PROTOCOL = "app.http_protocol:UpgradeIgnoringProtocol"


def start_service(workdir: Path, *, http: str = PROTOCOL) -> tuple[subprocess.Popen[bytes], str]:
    """One uvicorn worker serving benchmarks.service_app on workdir's SQLite database (made at
    the first start) with `http` (uvicorn's name or an import string) as its HTTP/1.1
    implementation: the process and its URL, once it answers."""
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    env = {
        **os.environ,
        "RISKPRICING_DATABASE_URL": f"sqlite:///{workdir / 'bench.db'}",
        "RISKPRICING_BOOTSTRAP_API_KEY": KEY,
    }
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "benchmarks.service_app:app",
            "--port",
            str(port),
            "--workers",
            "1",
            "--http",
            http,
            "--log-level",
            "warning",
            "--no-access-log",
        ],
        env=env,
    )
    for _ in range(600):
        try:
            if httpx.get(base + "/healthz").status_code == 200:
                return server, base
        except httpx.HTTPError:
            time.sleep(0.1)
    server.terminate()
    raise RuntimeError("the service did not start")


def activate_prior_and_calibration(
    http: httpx.Client, vehicle_ids: list[str]
) -> tuple[float, float]:
    """Give each vehicle thin counts, then fit and activate a fleet prior and an EUR
    calibration (over the first 1,000 vehicles' claims): the seconds each took."""
    for vehicle_id, matrix in zip(vehicle_ids, thin_fleet(len(vehicle_ids), seed=3), strict=True):
        http.post(
            f"/v1/vehicles/{vehicle_id}/state-counts",
            json={"config": {}, "transition_counts": matrix, "n_trips": 3},
        ).raise_for_status()
    start = time.perf_counter()
    http.post("/v1/priors", json={"source": "fleet", "activate": True}).raise_for_status()
    prior_s = time.perf_counter() - start
    rows = claim_rows(http, vehicle_ids[:1000], seed=4)
    start = time.perf_counter()
    http.post(
        "/v1/calibrations", json={"currency": "EUR", "rows": rows, "activate": True}
    ).raise_for_status()
    return prior_s, time.perf_counter() - start


def quote_script(path: Path) -> Path:
    """A wrk script posting QUOTE."""
    path.write_text(
        'wrk.method = "POST"\n'
        f"wrk.body = {json.dumps(json.dumps(QUOTE))}\n"
        'wrk.headers["Content-Type"] = "application/json"\n'
        f'wrk.headers["Authorization"] = "Bearer {KEY}"\n'
    )
    return path


def sequence_script(path: Path, template: str, count: int) -> None:
    """A wrk script posting `template` with vehicle ids 0, 1, 2, ... (never one twice while
    fewer than `count` are sent)."""
    path.write_text(
        'wrk.method = "POST"\n'
        'wrk.headers["Content-Type"] = "application/json"\n'
        f'wrk.headers["Authorization"] = "Bearer {KEY}"\n'
        "local n = 0\n"
        "request = function()\n"
        f"  local body = string.format({json.dumps(template)}, n % {count})\n"
        "  n = n + 1\n"
        "  return wrk.format(nil, nil, nil, body)\n"
        "end\n"
    )


def decode_only(body: bytes) -> int:
    """orjson plus numpy: the floor of any JSON trip endpoint."""
    document = orjson.loads(body)
    arrays = {
        name: np.array(values, dtype=np.float64) for name, values in document["frames"].items()
    }
    return int(arrays["t_s"].size)


def wrk(
    url: str, *, duration: int, connections: int, script: Path | None
) -> tuple[float, str, str]:
    command = ["wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--latency"]
    if script is not None:
        command += ["-s", str(script)]
    output = subprocess.run([*command, url], capture_output=True, text=True, check=True).stdout
    if "Non-2xx" in output:
        raise RuntimeError("wrk saw errors:\n" + output)
    return _figures(output)


def _figures(output: str) -> tuple[float, str, str]:
    """Requests/sec and the p50 and p99 latency of wrk's report (the latency distribution's
    lines, which start with the percentile: "Req/Sec" lines have percentages too)."""
    rate = re.search(r"Requests/sec:\s+([\d.]+)", output)
    p50 = re.search(r"^\s+50%\s+(\S+)\s*$", output, re.M)
    p99 = re.search(r"^\s+99%\s+(\S+)\s*$", output, re.M)
    if rate is None or p50 is None or p99 is None:
        raise RuntimeError("wrk's report is not the one expected:\n" + output)
    return float(rate.group(1)), p50.group(1), p99.group(1)


def wrk_counted(
    url: str, *, duration: int, connections: int, script: Path
) -> tuple[tuple[float, str, str], int]:
    """`wrk` and how many requests it sent."""
    command = ["wrk", "-t1", f"-c{connections}", f"-d{duration}s", "--latency", "-s", str(script)]
    output = subprocess.run([*command, url], capture_output=True, text=True, check=True).stdout
    if "Non-2xx" in output:
        raise RuntimeError("wrk saw errors:\n" + output)
    sent = int(re.search(r"(\d+) requests in", output).group(1))  # type: ignore[union-attr]
    return _figures(output), sent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=int, default=10)
    parser.add_argument("--connections", type=int, default=32)
    parser.add_argument("--trips", type=int, default=10)
    parser.add_argument("--frames", type=int, default=100_000)
    parser.add_argument("--fleet", type=int, default=100, help="Vehicles of the fleet run.")
    parser.add_argument(
        "--cold", type=int, default=3000, help="Vehicles for the cold run (each quoted once)."
    )
    parser.add_argument("--cold-duration", type=int, default=2)
    args = parser.parse_args()
    if shutil.which("wrk") is None:
        sys.exit("wrk is needed: apt-get install wrk")

    workdir = Path(tempfile.mkdtemp(prefix="riskpricing-bench-"))
    server, base = start_service(workdir)
    headers = {"Authorization": f"Bearer {KEY}"}
    try:
        bodies = trip_bodies(args.trips, args.frames)
        with httpx.Client(
            base_url=base, headers={**headers, "Content-Type": "application/json"}, timeout=120
        ) as http:
            # Warm-up (compiles the kernels in the server) on another vehicle.
            http.post("/v1/vehicles/warm-up/trips", content=bodies[0]).raise_for_status()
            start = time.perf_counter()
            for body in bodies:
                http.post("/v1/vehicles/bench-car/trips", content=body).raise_for_status()
            post_s = time.perf_counter() - start
            http.post("/v1/quotes", json=QUOTE).raise_for_status()
            fleet_trip = trip_bodies(1, 20_000)[0]
            for index in range(args.fleet):
                http.post(
                    f"/v1/vehicles/fleet-{index}/trips", content=fleet_trip
                ).raise_for_status()
        start = time.perf_counter()
        frames = sum(decode_only(body) for body in bodies)
        decode_s = time.perf_counter() - start

        script = quote_script(workdir / "quote.lua")
        fleet_script = workdir / "fleet.lua"
        template = json.dumps({**QUOTE, "vehicle_id": "fleet-%d"})
        fleet_script.write_text(
            'wrk.method = "POST"\n'
            'wrk.headers["Content-Type"] = "application/json"\n'
            f'wrk.headers["Authorization"] = "Bearer {KEY}"\n'
            "local n = 0\n"
            "request = function()\n"
            "  n = n + 1\n"
            f"  local body = string.format({json.dumps(template)}, n % {args.fleet})\n"
            "  return wrk.format(nil, nil, nil, body)\n"
            "end\n"
        )
        noop = wrk(
            base + "/noop", duration=args.duration, connections=args.connections, script=None
        )
        quotes = wrk(
            base + "/v1/quotes", duration=args.duration, connections=args.connections, script=script
        )
        fleet = wrk(
            base + "/v1/quotes",
            duration=args.duration,
            connections=args.connections,
            script=fleet_script,
        )
        group = httpx.get(base + "/noop/group-commit").json()

        # The same runs with an active fleet prior and calibration.
        with httpx.Client(base_url=base, headers=headers, timeout=600) as http:
            cold_ids = [f"cold-{index}" for index in range(args.cold)]
            prior_s, calibration_s = activate_prior_and_calibration(http, cold_ids)
            priced = http.post("/v1/quotes", json=QUOTE).json()
            if priced["basis"] != "posterior_mean" or priced["calibration_id"] is None:
                raise RuntimeError(f"the quote did not use the prior and calibration: {priced}")
        # The no-op again, just before: the machine's speed drifts over a run of minutes, and
        # these ratios are against what the same process does at the same time.
        noop_again = wrk(
            base + "/noop", duration=args.duration, connections=args.connections, script=None
        )
        warm_quotes = wrk(
            base + "/v1/quotes", duration=args.duration, connections=args.connections, script=script
        )
        # Warm the fleet's posteriors (one pass), then measure.
        wrk(base + "/v1/quotes", duration=1, connections=args.connections, script=fleet_script)
        warm_fleet = wrk(
            base + "/v1/quotes",
            duration=args.duration,
            connections=args.connections,
            script=fleet_script,
        )
        cold_script = workdir / "cold.lua"
        sequence_script(cold_script, json.dumps({**QUOTE, "vehicle_id": "cold-%d"}), args.cold)
        cold, cold_requests = wrk_counted(
            base + "/v1/quotes",
            duration=args.cold_duration,
            connections=args.connections,
            script=cold_script,
        )
        if cold_requests >= args.cold:
            print(f"warning: the cold run sent {cold_requests} quotes for {args.cold} vehicles")
    finally:
        server.terminate()
        server.wait(timeout=30)
        shutil.rmtree(workdir, ignore_errors=True)

    print(f"one uvicorn worker, SQLite, wrk -t1 -c{args.connections} -d{args.duration}s")
    print(f"no-op endpoint:   {noop[0]:9.0f} req/s   p50 {noop[1]:>8}  p99 {noop[2]:>8}")
    print(
        f"POST /v1/quotes:  {quotes[0]:9.0f} req/s   p50 {quotes[1]:>8}  p99 {quotes[2]:>8}"
        f"   ({100 * quotes[0] / noop[0]:.0f}% of the no-op rate; target >= 40%)"
    )
    print(
        f"  over {args.fleet} vehicles: {fleet[0]:5.0f} req/s   p50 {fleet[1]:>8}  "
        f"p99 {fleet[2]:>8}   ({100 * fleet[0] / noop[0]:.0f}% of the no-op rate)"
    )
    print(f"  quotes per group commit: {group['units'] / max(group['groups'], 1):.1f}")
    print(
        f"with a fleet prior ({prior_s:.2f} s to fit over {args.cold + args.fleet + 2} vehicles) "
        f"and a calibration ({calibration_s:.2f} s over 1,000 vehicles), warm:"
    )
    print(
        f"no-op endpoint:   {noop_again[0]:9.0f} req/s   p50 {noop_again[1]:>8}  "
        f"p99 {noop_again[2]:>8}   (again, just before)"
    )
    print(
        f"POST /v1/quotes:  {warm_quotes[0]:9.0f} req/s   p50 {warm_quotes[1]:>8}  "
        f"p99 {warm_quotes[2]:>8}   ({100 * warm_quotes[0] / noop_again[0]:.0f}% of the no-op "
        "rate; target >= 40%)"
    )
    print(
        f"  over {args.fleet} vehicles: {warm_fleet[0]:5.0f} req/s   p50 {warm_fleet[1]:>8}  "
        f"p99 {warm_fleet[2]:>8}   ({100 * warm_fleet[0] / noop_again[0]:.0f}% of the no-op rate)"
    )
    print(
        f"  cold, {cold_requests} vehicles each quoted once: {cold[0]:5.0f} req/s   "
        f"p50 {cold[1]:>8}  p99 {cold[2]:>8}   "
        f"({100 * cold[0] / noop_again[0]:.0f}% of the no-op rate)"
    )
    post_rate, decode_rate = frames / post_s, frames / decode_s
    print(
        f"POST .../trips ({args.trips} trips of {args.frames:,} frames): "
        f"{post_rate / 1e6:.2f} M frames/s"
    )
    print(
        f"orjson + numpy decode of the same bodies: {decode_rate / 1e6:.2f} M frames/s "
        f"(trips at {100 * post_rate / decode_rate:.0f}%; target >= 50%)"
    )


if __name__ == "__main__":
    main()
