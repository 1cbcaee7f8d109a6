"""What h11 would cost the warm quote path against httptools, over HTTP.

    python -m benchmarks.bench_http [--rounds 10] [--duration 5] [--connections 32]

Two uvicorn workers on one SQLite database: one on httptools as `riskpricing serve` runs it
(app/http_protocol.py), one on h11. A vehicle with trips, a fleet prior and a calibration are
made once; then each round runs, on each worker in turn (the order alternating between rounds),
wrk on the no-op endpoint and on the warm quote (benchmarks/bench_service.py's pieces). Reports
the median and the range over the rounds of each rate, of each quote rate against the no-op of
its own HTTP implementation, and of h11's quote rate against httptools' in the same round; and
the same for the server's CPU time per request (user plus system, from /proc), which the other
programs of a shared machine disturb far less than the rates.
Needs wrk (Debian: `apt-get install wrk`).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import httpx

from benchmarks.bench_service import (
    KEY,
    PROTOCOL,
    QUOTE,
    activate_prior_and_calibration,
    quote_script,
    start_service,
    trip_bodies,
    wrk,
    wrk_counted,
)

IMPLEMENTATIONS = {"httptools": PROTOCOL, "h11": "h11"}


def cpu_s(pid: int) -> float:
    """User plus system CPU seconds of a process so far (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measured(
    server: subprocess.Popen[bytes], url: str, script: Path, *, duration: int, connections: int
) -> tuple[float, float, str, str]:
    """wrk on url: requests per second, the server's CPU microseconds per request (which other
    programs on the machine disturb far less than the rate), p50 and p99."""
    before = cpu_s(server.pid)
    (rate, p50, p99), sent = wrk_counted(
        url, duration=duration, connections=connections, script=script
    )
    return rate, 1e6 * (cpu_s(server.pid) - before) / sent, p50, p99


def spread(values: list[float]) -> str:
    return (
        f"median {statistics.median(values):8.1f}  (min {min(values):.1f}, max {max(values):.1f})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--duration", type=int, default=5)
    parser.add_argument("--connections", type=int, default=32)
    parser.add_argument("--fleet", type=int, default=300, help="Vehicles the prior is fit on.")
    args = parser.parse_args()
    if shutil.which("wrk") is None:
        sys.exit("wrk is needed: apt-get install wrk")

    workdir = Path(tempfile.mkdtemp(prefix="riskpricing-bench-http-"))
    servers: dict[str, tuple[subprocess.Popen[bytes], str]] = {}
    try:
        for name, implementation in IMPLEMENTATIONS.items():
            servers[name] = start_service(workdir, http=implementation)
        headers = {"Authorization": f"Bearer {KEY}", "Content-Type": "application/json"}
        with httpx.Client(base_url=servers["httptools"][1], headers=headers, timeout=600) as client:
            for body in trip_bodies(3, 20_000):
                client.post("/v1/vehicles/bench-car/trips", content=body).raise_for_status()
            activate_prior_and_calibration(client, [f"fleet-{i}" for i in range(args.fleet)])
        script = quote_script(workdir / "quote.lua")
        noop_script = workdir / "noop.lua"
        noop_script.write_text('wrk.method = "GET"\n')
        for name, (_, base) in servers.items():
            quoted = httpx.post(base + "/v1/quotes", json=QUOTE, headers=headers).json()
            if quoted["basis"] != "posterior_mean" or quoted["calibration_id"] is None:
                raise RuntimeError(f"{name}'s quote did not use the prior and calibration")
            # Warm-up: the posterior integrated, the caches filled, the code paths run.
            wrk(base + "/v1/quotes", duration=2, connections=args.connections, script=script)

        rates: dict[str, dict[str, list[float]]] = {
            name: {"noop": [], "quote": [], "noop_cpu": [], "quote_cpu": []}
            for name in IMPLEMENTATIONS
        }
        for round_index in range(args.rounds):
            order = list(IMPLEMENTATIONS)
            if round_index % 2:
                order.reverse()
            for name in order:
                server, base = servers[name]
                runs = {
                    "noop": measured(
                        server,
                        base + "/noop",
                        noop_script,
                        duration=args.duration,
                        connections=args.connections,
                    ),
                    "quote": measured(
                        server,
                        base + "/v1/quotes",
                        script,
                        duration=args.duration,
                        connections=args.connections,
                    ),
                }
                for kind, (rate, cpu_us, _, _) in runs.items():
                    rates[name][kind].append(rate)
                    rates[name][kind + "_cpu"].append(cpu_us)
                quote = runs["quote"]
                print(
                    f"round {round_index + 1:2d} {name:9s}  no-op {runs['noop'][0]:7.0f} req/s "
                    f"{runs['noop'][1]:6.0f} us CPU   quote {quote[0]:7.0f} req/s "
                    f"{quote[1]:6.0f} us CPU (p50 {quote[2]}, p99 {quote[3]})",
                    flush=True,
                )
    finally:
        for server, _ in servers.values():
            server.terminate()
            server.wait(timeout=30)
        shutil.rmtree(workdir, ignore_errors=True)

    print(
        f"\none uvicorn worker each, SQLite, wrk -t1 -c{args.connections} -d{args.duration}s, "
        f"{args.rounds} rounds alternating, warm quotes with a fleet prior and a calibration"
    )
    for name in IMPLEMENTATIONS:
        figures = rates[name]
        print(f"{name:9s} no-op req/s          {spread(figures['noop'])}")
        print(f"{name:9s} quote req/s          {spread(figures['quote'])}")
        ratios = [100 * q / n for q, n in zip(figures["quote"], figures["noop"], strict=True)]
        print(f"{name:9s} quote/no-op rate %   {spread(ratios)}")
        print(f"{name:9s} no-op CPU us/request {spread(figures['noop_cpu'])}")
        print(f"{name:9s} quote CPU us/request {spread(figures['quote_cpu'])}")
    h11, tools = rates["h11"], rates["httptools"]
    paired = [100 * (1 - a / b) for a, b in zip(h11["quote"], tools["quote"], strict=True)]
    print(f"h11's cost, % of httptools' quote rate in the same round:       {spread(paired)}")
    paired = [100 * (a / b - 1) for a, b in zip(h11["quote_cpu"], tools["quote_cpu"], strict=True)]
    print(f"h11's cost, % more CPU per quote than httptools in the same round: {spread(paired)}")


if __name__ == "__main__":
    main()
