"""`riskpricing`: serve, migrate, create a tenant, export the OpenAPI spec."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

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


def openapi_document() -> str:
    """The OpenAPI document of the app, as committed in openapi/openapi.json."""
    from app.config import Settings
    from app.main import create_app

    spec = create_app(Settings(migrate_on_start=False)).openapi()
    return json.dumps(spec, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="riskpricing", description=__doc__)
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
        help="the model family its quotes use, paper or per_state (SPEC 11; default: paper)",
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
    args = parser.parse_args(argv)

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

    uvicorn.run("app.main:app", host=args.host, port=args.port, workers=args.workers)
    return 0


def _create_tenant(name: str, state_space: str | None, model_family: str) -> int:
    from app.config import get_settings
    from app.db.engine import make_engine, make_session_factory, make_write_engine
    from app.errors import ServiceError
    from app.schemas.common import MODEL_FAMILIES, StateSpaceConfig
    from app.services.codec import space_from_config, space_to_json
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
