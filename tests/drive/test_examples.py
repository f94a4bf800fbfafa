"""The canopen example scripts of examples/ run as a user runs them: each against a ``hil drive``
process (built-in inertia) on its own emulated bus, the script a process of its own; it must exit 0
and print what its docstring promises."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from support import wait_clients

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
SLOW = os.environ.get("HIL_TIME_SCALE", "4")  # canopen's state timeouts assume an idle host


def run_example(processes, start_bus, script: str) -> str:  # type: ignore[no-untyped-def]
    name = start_bus()
    processes.hil("drive", "--axis", "1", "--can", f"hil:{name}", "--mech", "inertia:3e-4:1e-4",
                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wait_clients(name, 1)
    out = subprocess.run([sys.executable, str(EXAMPLES / script), "--channel", name, "--slow", SLOW],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


@pytest.mark.timeout(180)
@pytest.mark.slow
def test_profile_position_example(processes, start_bus) -> None:  # type: ignore[no-untyped-def]
    lines = run_example(processes, start_bus, "canopen_402_pp.py").splitlines()
    assert [line.split(":")[0] for line in lines] == ["target 16384 counts", "target -8192 counts", "target 0 counts"]


@pytest.mark.timeout(180)
@pytest.mark.slow
def test_sdo_only_example(processes, start_bus) -> None:  # type: ignore[no-untyped-def]
    lines = run_example(processes, start_bus, "canopen_402_sdo_only.py").splitlines()
    assert lines[0] == "power-on mode: NO MODE"
    assert lines[1].startswith("profile velocity: ") and lines[1].endswith("state OPERATION ENABLED")
    assert lines[2].startswith("homing: attained, position ")
    assert abs(int(lines[2].rsplit(" ", 1)[1]) - 1000) <= 16  # 0x607C at the home position, held there
    assert lines[3].endswith("OPERATION ENABLED")
