"""The README's shell blocks run as written from a fresh clone.

Every command of a ```sh block that calls the project's tool goes through `scripts/` (plain
`riskpricing` is not on a fresh clone's PATH), every `scripts/...` it names exists and is
executable, and every `scripts/riskpricing` invocation parses under the real command line.
The `simulate-fleet` invocation is run, and the output the README shows for it (and the head of
the claims file it writes) must be what it prints.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
from pathlib import Path
from typing import Any

import pytest

from app.cli import main

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def shell_blocks() -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", README, flags=re.MULTILINE | re.DOTALL)


def commands() -> list[str]:
    """Each command of the sh blocks: continuation lines and quoted newlines joined, comment
    lines dropped."""
    found = []
    for block in shell_blocks():
        pending = ""
        for line in block.replace("\\\n", " ").splitlines():
            if not pending and (not line.strip() or line.strip().startswith("#")):
                continue
            pending = f"{pending}\n{line}" if pending else line.strip()
            try:
                shlex.split(pending, comments=True)
            except ValueError:  # a quotation still open: the command goes on
                continue
            found.append(pending)
            pending = ""
        assert not pending, pending
    return found


def tool_invocations() -> list[list[str]]:
    """The argument lists of `scripts/riskpricing` calls, up to a pipe, redirection or comment."""
    invocations = []
    for command in commands():
        words = shlex.split(command, comments=True)
        if words[:1] == ["scripts/riskpricing"]:
            end = next((i for i, w in enumerate(words) if w in {"|", "&", "2>&1", ">"}), None)
            invocations.append(words[1:end])
    return invocations


class _StopAfterParsingError(Exception):
    def __init__(self, namespace: argparse.Namespace) -> None:
        self.namespace = namespace


def parse(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> argparse.Namespace:
    """The namespace `riskpricing` parses `argv` into, without running the command."""
    parse_args = argparse.ArgumentParser.parse_args

    def parse_only(self: argparse.ArgumentParser, *args: Any, **kwargs: Any) -> Any:
        raise _StopAfterParsingError(parse_args(self, *args, **kwargs))

    with monkeypatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", parse_only)
        with pytest.raises(_StopAfterParsingError) as parsed:
            main(argv)
    return parsed.value.namespace


def test_the_readme_calls_the_tool_through_scripts_and_every_script_exists() -> None:
    for command in commands():
        first = shlex.split(command, comments=True)[0]
        assert first not in {"riskpricing", ".venv/bin/riskpricing"}, command
        if first.startswith("scripts/"):
            assert os.access(ROOT / first, os.X_OK), command
    assert len(tool_invocations()) >= 5  # --help, simulate-fleet (twice) and upload (twice)


@pytest.mark.parametrize("argv", tool_invocations(), ids=" ".join)
def test_every_invocation_in_the_readme_parses(
    argv: list[str], monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    if argv == ["--help"]:
        with pytest.raises(SystemExit) as exited:
            main(argv)
        assert exited.value.code == 0
        assert "simulate-fleet" in capsys.readouterr().out
    else:
        assert parse(argv, monkeypatch).command == argv[0]


def test_the_readmes_simulated_fleet_is_what_the_command_writes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    (argv,) = [a for a in tool_invocations() if a[0] == "simulate-fleet" and "--format" not in a]
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    shown = re.search(
        re.escape(shlex.join(["scripts/riskpricing", *argv])) + r"\n((?:# .*\n)+)", README
    )
    assert shown is not None
    printed = capsys.readouterr().out.splitlines()
    assert [line.removeprefix("# ") for line in shown.group(1).splitlines()] == printed
    out = Path(argv[argv.index("--out") + 1])
    head = re.search(
        rf"head -3 {re.escape(str(out / 'claims-2025.csv'))}\n((?:# .*\n){{3}})", README
    )
    assert head is not None
    claims = (tmp_path / out / "claims-2025.csv").read_text(encoding="utf-8").splitlines()
    assert [line.removeprefix("# ") for line in head.group(1).splitlines()] == claims[:3]
