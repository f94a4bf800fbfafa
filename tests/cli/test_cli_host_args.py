"""hil host checks its arguments before any work (issue 14): a bad target or parameter is named in one
line before the command attaches to a system, so with no system up it is that line, not "not up"."""

from __future__ import annotations

import pytest

from hil.cli.main import main


@pytest.mark.parametrize(("argv", "message"), [
    (["move", "1=x"], "bad target '1=x': expected AXIS=POSITION such as 1=0.5 (axes numbered from 1)"),
    (["move", "0=0.5"], "bad target '0=0.5': expected AXIS=POSITION such as 1=0.5 (axes numbered from 1)"),
    (["move", "1=0.1", "2=nan"], "bad target '2=nan': the value must be a finite number"),
    (["move", "--cartesian", "0.4,0.2"], "--cartesian '0.4,0.2': expected X,Y,Z,PHI"),
    (["move"], "give joint targets AXIS=POSITION or --cartesian X,Y,Z,PHI"),
    (["step", "1=inf"], "bad target '1=inf': the value must be a finite number"),
    (["download", "--axis", "1", "pid", "--param", "kp"], "bad --param 'kp': expected KEY=VALUE"),
])
def test_host_arguments_are_checked_before_attaching(argv: list[str], message: str,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    system = "nosuchsystem"  # not up: an argument checked after attaching would say so instead
    assert main(["host", *argv, "--system", system]) == 1
    out, err = capsys.readouterr()
    assert (out, err) == ("", f"error: {message}\n")
