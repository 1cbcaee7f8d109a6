"""What the repository itself promises: files SQLite makes are ignored."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_sqlites_database_log_and_index_files_are_ignored() -> None:
    names = ["riskpricing.db", "riskpricing.db-wal", "riskpricing.db-shm", "riskpricing.db-journal"]
    result = subprocess.run(
        ["git", "check-ignore", "--no-index", *names],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.stdout.split() == names
