"""`riskpricing upload FILE`: send a trip log as a batch and follow the job to its end.

It streams the file (never read whole), shows a progress bar while uploading and while the
job runs, and ends with the job's summary; the exit status is 0 when the job succeeded.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TextIO

import httpx

MEDIA_TYPES = {
    ".csv": "text/csv",
    ".ndjson": "application/x-ndjson",
    ".jsonl": "application/x-ndjson",
    ".parquet": "application/vnd.apache.parquet",
}
CHUNK = 1 << 20


def _bar(label: str, done: float, total: float, out: TextIO, suffix: str = "") -> None:
    share = min(1.0, done / total) if total > 0 else 1.0
    width = 30
    filled = round(share * width)
    out.write(f"\r{label:<10} [{'#' * filled}{'.' * (width - filled)}] {share:6.1%} {suffix}")
    out.flush()


def upload_file(
    path: Path,
    *,
    url: str,
    key: str | None,
    strict: bool = False,
    idempotency_key: str | None = None,
    out: TextIO = sys.stderr,
    poll_s: float = 0.5,
) -> int:
    """Upload `path` to the service at `url`; 0 if the job succeeded, 1 if not, 2 on misuse."""
    if not key:
        print("riskpricing upload: give --key or set RISKPRICING_API_KEY", file=out)
        return 2
    name = path.name.lower()
    compressed = name.endswith(".gz")
    media = MEDIA_TYPES.get(Path(name.removesuffix(".gz")).suffix)
    if media is None:
        print(f"riskpricing upload: {path.name}: not .csv, .ndjson, .jsonl or .parquet", file=out)
        return 2
    size = path.stat().st_size
    headers = {"Authorization": f"Bearer {key}", "Content-Type": media, "Content-Length": str(size)}
    if compressed:
        headers["Content-Encoding"] = "gzip"
    if idempotency_key:
        headers["Idempotency-Key"] = idempotency_key

    def body() -> Iterator[bytes]:
        sent = 0
        with path.open("rb") as file:
            while chunk := file.read(CHUNK):
                sent += len(chunk)
                _bar("uploading", sent, size, out, f"{sent / 1e6:,.1f}/{size / 1e6:,.1f} MB")
                yield chunk
        out.write("\n")

    with httpx.Client(base_url=url, timeout=httpx.Timeout(60.0, read=600.0)) as client:
        response = client.post(
            "/v1/batches",
            content=body(),
            headers=headers,
            params={"strict": "true"} if strict else None,
        )
        if response.status_code not in (200, 202):
            print(f"riskpricing upload: {response.status_code}: {response.text}", file=out)
            return 1
        job: dict[str, Any] = response.json()
        while job["status"] in ("queued", "running"):
            progress = job["progress"]
            _bar(
                job["status"],
                progress["bytes_read"],
                job["size_bytes"],
                out,
                f"{progress['rows_read']:,} rows, {progress['errors']} errors",
            )
            time.sleep(poll_s)
            job = client.get(
                f"/v1/batches/{job['job_id']}", headers={"Authorization": f"Bearer {key}"}
            ).json()
    progress = job["progress"]
    _bar(job["status"], 1, 1, out, f"{progress['rows_read']:,} rows")
    out.write("\n")
    print(
        f"job {job['job_id']} {job['status']}: {progress['rows_read']:,} rows, "
        f"{progress['trips_applied']} trips applied, {progress['trips_duplicate']} already "
        f"recorded, {progress['trips_failed']} failed, {progress['vehicles_done']} vehicles, "
        f"{progress['errors']} errors (read {progress['read_s']} s, apply {progress['apply_s']} s)",
        file=out,
    )
    for error in job["errors"][:10]:
        print(f"  {error}", file=out)
    return 0 if job["status"] == "succeeded" else 1
