"""What the repository itself promises: files SQLite makes are ignored, and its text cites its
own docs (a reader of the repository has no other)."""

from __future__ import annotations

import re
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


#: A citation of a document the repository does not ship: the spec it was built from.
SPEC_CITATION = re.compile(r"\.\./shared|SPEC\.md|\bSPEC\b")
#: What a user of the repository reads: it must stand alone.
SHIPPED = ["README.md", "docs", "app", "models", "openapi", "migrations", "benchmarks", "tests"]


def test_the_repository_cites_its_own_docs_not_a_spec_it_does_not_ship() -> None:
    files = subprocess.run(
        ["git", "ls-files", "-z", "--", *SHIPPED], cwd=ROOT, capture_output=True, check=True
    ).stdout.split(b"\0")
    assert len(files) > 100
    citing = []
    for name in filter(None, files):
        path = ROOT / name.decode()
        if path.suffix not in {".md", ".py", ".json", ".toml", ".txt", ".ini", ""}:
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            if SPEC_CITATION.search(line) and path != Path(__file__):
                citing.append(f"{name.decode()}:{number}: {line.strip()}")
    assert not citing, "\n".join(citing)
