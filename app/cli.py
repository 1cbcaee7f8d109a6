"""`riskpricing`: serve, migrate, create a tenant, export the OpenAPI spec, upload a trip log,
simulate a fleet."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

OPENAPI_PATH = Path(__file__).resolve().parent.parent / "openapi" / "openapi.json"


def _seconds(text: str) -> float:
    """A number of seconds, 0 or more (an argparse type)."""
    try:
        seconds = float(text)
    except ValueError:
        seconds = -1.0
    if not seconds >= 0:  # also NaN
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds >= 0")
    return seconds


def _positive(text: str) -> int:
    """A whole number, 1 or more (an argparse type)."""
    try:
        number = int(text)
    except ValueError:
        number = 0
    if number < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number >= 1")
    return number


def openapi_document() -> str:
    """The OpenAPI document of the app, as committed in openapi/openapi.json."""
    from app.config import Settings
    from app.main import create_app

    spec = create_app(Settings(migrate_on_start=False)).openapi()
    return json.dumps(spec, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


class _Version(argparse.Action):
    """`--version`: the service's release and the model's version (docs/service.md, "Data and
    versions"); the model is imported only when asked."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, help="print the versions and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> None:
        from app.version import SERVICE_VERSION
        from models import MODEL_VERSION

        print(f"riskpricing {SERVICE_VERSION} (model {MODEL_VERSION})")
        parser.exit()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="riskpricing", description=__doc__)
    parser.add_argument("--version", action=_Version)
    commands = parser.add_subparsers(dest="command", required=True)
    serve = commands.add_parser("serve", help="migrate the database, then serve HTTP")
    serve.add_argument("--host", default="127.0.0.1")
    serve.add_argument("--port", type=int, default=8000)
    serve.add_argument("--workers", type=int, default=1)
    commands.add_parser("migrate", help="bring the database to the newest schema")
    tenant = commands.add_parser("create-tenant", help="create a tenant and print its API key")
    tenant.add_argument("name")
    tenant.add_argument("--state-space", help="JSON state-space config for its new vehicles")
    tenant.add_argument(
        "--model-family",
        default="paper",
        help="the model family its quotes use, paper or per_state (default: paper)",
    )
    export = commands.add_parser("export-openapi", help="write the OpenAPI document")
    export.add_argument("path", nargs="?", type=Path, default=OPENAPI_PATH)
    upload = commands.add_parser(
        "upload",
        help="upload a trip log and follow its batch job",
        description="Upload a trip log as a batch and wait for its job: bars on a terminal, "
        "plain progress lines otherwise. Connection errors and 5xx are retried with backoff "
        "(the same Idempotency-Key each time, so a retry makes no second job); a 4xx is not.",
        epilog="exit status: 0 the job succeeded, 1 it failed, 2 misuse (no key, unknown file "
        "type, unreadable file), 3 a request refused (4xx) or the service out of reach after "
        "the retries, 4 still running at --timeout (the job id is printed), 5 the job "
        "succeeded but some trips failed (bad rows: printed, those trips left out), "
        "130 interrupted",
    )
    upload.add_argument("file", type=Path, help=".csv, .ndjson, .jsonl or .parquet, maybe .gz")
    upload.add_argument("--url", default=os.environ.get("RISKPRICING_URL", "http://127.0.0.1:8000"))
    upload.add_argument(
        "--key",
        default=os.environ.get("RISKPRICING_API_KEY"),
        help="API key (default: $RISKPRICING_API_KEY)",
    )
    upload.add_argument("--strict", action="store_true", help="fail the file on one bad row")
    upload.add_argument(
        "--idempotency-key",
        help="the same key and file give the same job (default: a new key per invocation)",
    )
    upload.add_argument(
        "--timeout",
        type=_seconds,
        metavar="SECONDS",
        help="how long to wait for the job once uploaded (default: a day); 0 waits as long "
        "as it takes",
    )
    simulate = commands.add_parser(
        "simulate-fleet",
        help="write a simulated fleet's trip log and claims, to try the service on",
        description="Simulate a fleet with models.simulate and write its trip log (for "
        "`riskpricing upload`), a year of claims consistent with it (for POST "
        "/v1/calibrations) and each vehicle's true parameters. The same seed gives the same "
        "files.",
    )
    simulate.add_argument("--out", type=Path, default=Path("fleet"), help="default: ./fleet")
    simulate.add_argument("--vehicles", type=_positive, default=60, help="default: 60")
    simulate.add_argument("--trips", type=_positive, default=40, help="per vehicle; default: 40")
    simulate.add_argument("--seed", type=int, default=2025, help="default: 2025")
    simulate.add_argument("--format", choices=("csv.gz", "parquet"), default="csv.gz")
    args = parser.parse_args(argv)

    if args.command == "simulate-fleet":
        return _simulate_fleet(args.out, args.vehicles, args.trips, args.seed, args.format)

    if args.command == "upload":
        from app.upload_client import DEFAULT_TIMEOUT_S, upload_file

        timeout_s = DEFAULT_TIMEOUT_S if args.timeout is None else args.timeout or None
        return upload_file(
            args.file,
            url=args.url,
            key=args.key,
            strict=args.strict,
            idempotency_key=args.idempotency_key,
            timeout_s=timeout_s,
        )

    if args.command == "export-openapi":
        args.path.parent.mkdir(parents=True, exist_ok=True)
        args.path.write_text(openapi_document(), encoding="utf-8")
        print(f"wrote {args.path}")
        return 0

    from app.config import get_settings
    from app.db.migrate import upgrade_to_head

    settings = get_settings()
    upgrade_to_head(settings.database_url)
    if args.command == "migrate":
        return 0
    if args.command == "create-tenant":
        return _create_tenant(args.name, args.state_space, args.model_family)
    import uvicorn

    from app.http_protocol import UpgradeIgnoringProtocol

    # The kernels compiled (or found in numba's cache) by a child first, so that every worker
    # loads them from the cache: a process that compiles them keeps LLVM's memory, 60 MB
    # (docs/service.md, "Memory"). Should the child fail, each worker compiles its own.
    subprocess.run([sys.executable, "-c", "import models; models.warm_up()"], check=False)

    uvicorn.run(
        "app.main:app",
        host=args.host,
        port=args.port,
        workers=args.workers,
        # httptools, serving a request that offers an HTTP/2 upgrade as plain HTTP/1.1
        # (docs/service.md, "HTTP clients and the documentation pages"); every worker gets it.
        http=UpgradeIgnoringProtocol,
    )
    return 0


def _simulate_fleet(out: Path, n_vehicles: int, n_trips: int, seed: int, file_format: str) -> int:
    from app.simulated_fleet import simulate_fleet

    if not 0 <= seed < 2**63:
        print(f"riskpricing: invalid --seed {seed}: it must lie in 0..2**63-1", file=sys.stderr)
        return 2
    fleet = simulate_fleet(
        out,
        n_vehicles=n_vehicles,
        trips_per_vehicle=n_trips,
        seed=seed,
        trip_log_format="parquet" if file_format == "parquet" else "csv.gz",
    )
    print(
        f"wrote {fleet.trip_log}: {fleet.n_vehicles} vehicles, {fleet.n_trips:,} trips, "
        f"{fleet.n_frames:,} rows"
    )
    print(f"wrote {fleet.claims}: {fleet.n_vehicles} vehicle-years, {fleet.n_claims:,} claims")
    print(f"wrote {fleet.vehicles}: each vehicle's true alpha, beta, p0, p3 and h0")
    return 0


def _create_tenant(name: str, state_space: str | None, model_family: str) -> int:
    from app.config import get_settings
    from app.db.engine import make_engine, make_session_factory, make_write_engine
    from app.errors import ServiceError
    from app.schemas.common import MODEL_FAMILIES, StateSpaceConfig
    from app.services.state_spaces import space_from_config, space_to_json
    from app.services.tenants import create_tenant

    settings = get_settings()
    family = next((known for known in MODEL_FAMILIES if known == model_family), None)
    if family is None:
        print(
            f"riskpricing: invalid --model-family {model_family!r}: one of "
            + ", ".join(MODEL_FAMILIES),
            file=sys.stderr,
        )
        return 2
    config = None
    if state_space:
        try:
            space = space_from_config(
                StateSpaceConfig.model_validate_json(state_space),
                max_intervals=settings.max_intervals,
            )
        except (ValueError, ServiceError) as exc:
            print(f"riskpricing: invalid --state-space: {exc}", file=sys.stderr)
            return 2
        config = space_to_json(space)
    engine = make_write_engine(make_engine(settings.database_url))
    try:
        with make_session_factory(engine).begin() as session:
            _, key = create_tenant(session, name, state_space=config, model_family=family)
    except ServiceError as exc:
        print(f"riskpricing: {exc.detail}", file=sys.stderr)
        return 1
    finally:
        engine.dispose()
    print(f"tenant {name!r} created; its API key (shown only now):\n{key}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
