"""The README as a new user reads it (issue 14): it says how to reach ``hil`` (the .venv), and every ``hil``
command line in its shell blocks is one the real parser accepts (no option that does not exist)."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from hil.cli.main import build_parser

README = Path(__file__).parents[2] / "README.md"


def shell_lines() -> list[str]:
    blocks = re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S)
    lines = [line.split(" #", 1)[0].strip().rstrip("&").strip() for block in blocks for line in block.splitlines()]
    return [line for line in lines if line.startswith("hil ")]


def test_the_readme_says_how_to_reach_hil() -> None:
    # before: it never said to activate .venv, so "hil: command not found" after make demo
    text = " ".join(README.read_text().split())
    assert "source .venv/bin/activate" in text and "`.venv/bin/hil ...`" in text
    assert text.index("Reaching `hil`") < text.index("hil up ")  # before the first hil command


def test_the_readme_shows_the_discovery_commands() -> None:
    lines = shell_lines()
    for command in ("hil systems list", "hil firmware list", "hil firmware show", "hil up uniq --dry-run"):
        assert any(line.startswith(command) for line in lines), command


@pytest.mark.parametrize("line", shell_lines())
def test_every_hil_command_of_the_readme_parses(line: str) -> None:
    argv = shlex.split(line)[1:]
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        pytest.fail(f"README: {line!r} is refused by hil's parser (exit {exc.code})")
    assert callable(args.func)
