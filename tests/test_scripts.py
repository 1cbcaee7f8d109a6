"""scripts/serve, scripts/riskpricing and scripts/test install the package only when needed.

Each runs in a copy of the repository's scripts beside a fake `.venv` whose `python` logs its
arguments and whose `riskpricing` echoes them, so the test sees every pip call and nothing is
installed.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    """A directory with the real scripts, a pyproject.toml and a fake, installed-looking .venv."""
    shutil.copytree(ROOT / "scripts", tmp_path / "scripts")
    (tmp_path / "pyproject.toml").write_text('[project]\nname = "x"\n', encoding="utf-8")
    bin_dir = tmp_path / ".venv" / "bin"
    bin_dir.mkdir(parents=True)
    for name, body in {
        "python": f'echo "$*" >> {tmp_path / "pip.log"}',
        "riskpricing": 'echo "riskpricing $*"',
        "ruff": "true",
        "mypy": "true",
        "pytest": "true",
    }.items():
        (bin_dir / name).write_text(f"#!/usr/bin/env bash\n{body}\n", encoding="utf-8")
        (bin_dir / name).chmod(0o755)
    return tmp_path


def run(checkout: Path, *command: str) -> str:
    result = subprocess.run(
        [str(checkout / command[0]), *command[1:]],
        cwd=checkout,
        capture_output=True,
        text=True,
        check=True,
    )
    return result.stdout


def pip_installs(checkout: Path) -> list[str]:
    log = checkout / "pip.log"
    lines = log.read_text(encoding="utf-8").splitlines() if log.exists() else []
    return [line for line in lines if line.startswith("-m pip install --quiet -e")]


@pytest.mark.parametrize("script", ["scripts/serve", "scripts/riskpricing"])
def test_a_script_installs_once_then_again_only_after_pyproject_changes(
    checkout: Path, script: str
) -> None:
    assert run(checkout, script, "--port", "9000").strip().endswith("--port 9000")
    assert len(pip_installs(checkout)) == 1
    run(checkout, script)
    assert len(pip_installs(checkout)) == 1  # up to date: no second install
    with (checkout / "pyproject.toml").open("a", encoding="utf-8") as pyproject:
        pyproject.write('dependencies = ["numpy"]\n')
    run(checkout, script)
    assert len(pip_installs(checkout)) == 2


def test_an_install_with_extras_serves_a_plain_one_but_not_the_other_way(
    checkout: Path,
) -> None:
    run(checkout, "scripts/test")
    assert pip_installs(checkout) == [f"-m pip install --quiet -e {checkout}[dev]"]
    run(checkout, "scripts/serve")
    run(checkout, "scripts/test")
    assert len(pip_installs(checkout)) == 1
    (checkout / ".venv" / "bin" / "riskpricing").unlink()  # the copy alone is not trusted
    subprocess.run([str(checkout / "scripts/serve")], cwd=checkout, capture_output=True)
    assert len(pip_installs(checkout)) == 2


def test_scripts_riskpricing_runs_in_the_callers_directory(checkout: Path, tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    result = subprocess.run(
        [str(checkout / "scripts" / "riskpricing"), "migrate"],
        cwd=elsewhere,
        capture_output=True,
        text=True,
        check=True,
    )
    assert result.stdout == "riskpricing migrate\n"  # pip's own output goes to stderr
