"""A process that sends requests which could run away, so that a test can bound them.

`python -m tests.app.hostile_request_peer DATABASE_URL BATCH_DIR < requests.json` serves the
app on DATABASE_URL in this process (its default limits), sends each request of the JSON list
(`{"method", "path", "json"}`) with the bootstrap tenant's key and prints one JSON line per
answer (`{"status", "body"}`). The caller runs it under a timeout and kills it on expiry, and
its address space is capped, so that a request that allocates without bound fails the test
instead of hanging the suite or exhausting the machine.
"""

from __future__ import annotations

import json
import resource
import sys

from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app

KEY = "bootstrap-test-key-0123456789abcdef"
ADDRESS_SPACE_BYTES = 6 * 1024**3


def cap_address_space() -> None:
    """Cap this process's address space (a run-away allocation fails with MemoryError)."""
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE_BYTES, ADDRESS_SPACE_BYTES))


def main(database_url: str, batch_dir: str) -> None:
    cap_address_space()
    requests = json.load(sys.stdin)
    settings = Settings(
        database_url=database_url,
        batch_dir=batch_dir,
        run_batch_worker=False,
        bootstrap_api_key=KEY,
    )
    headers = {"Authorization": f"Bearer {KEY}"}
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        for request in requests:
            response = client.request(
                request["method"], request["path"], json=request["json"], headers=headers
            )
            print(json.dumps({"status": response.status_code, "body": response.json()}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
