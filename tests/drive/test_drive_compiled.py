"""The drive's compiled steady state (hil/servo_drive/_loop.c) against its Python path: one drive process on a
lock-step bus with a scripted master and mechanics (compiled_master.py), run with the compiled loop and
without it (``HIL_PURE_PYTHON=hil.servo_drive._loop``). Every frame the drive sends, on the bus and on the
``mech`` segment, with its bus time, is the same; the compiled run took most of its steps in C and handed
the others back (the handshake, refreshes of the controlword at the command's instant, an SDO read, a
fault and its reset, a mode change, shaft states missing or late, commands missing or out of range)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
from pathlib import Path

import can
import pytest
from support import start_bus_process, stop_process, unique_name, wait_clients

from hil import compiled

pytestmark = pytest.mark.skipif(
    compiled.load("hil.servo_drive._loop") is None or compiled.load("hil._native") is None,
    reason="hil/servo_drive/_loop.c or hil/_native.c not built, or HIL_PURE_PYTHON is set")

MASTER = str(Path(__file__).with_name("compiled_master.py"))
PERIODS = 2500


def run(processes, run_dir: Path, pure: bool, seed: int) -> tuple[list[str], int, int]:  # type: ignore[no-untyped-def]
    """(the drive's frames as the master saw them, its compiled steps, the steps it handed back)."""
    name = unique_name("drvc")
    server = start_bus_process(name, "--mode", "lockstep", "--hold", run_dir=run_dir)
    env = dict(os.environ)
    env.pop("HIL_PURE_PYTHON", None)
    if pure:
        env["HIL_PURE_PYTHON"] = "hil.servo_drive._loop"
    try:
        master = processes.python(MASTER, name, str(PERIODS), str(seed), stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, env=env)
        wait_clients(name, 1)
        drive = processes.hil("drive", "--axis", "1", "--can", f"hil:{name},timed=true", "--mech", "segment",
                              "--no-realtime", stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
        wait_clients(name, 2)
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            assert ctl.request("release")["ok"]
        out, err = master.communicate(timeout=120)
        assert master.returncode == 0, err.decode()
        drive.send_signal(signal.SIGTERM)
        summary, drive_err = drive.communicate(timeout=20)
        assert drive.returncode == 0, drive_err.decode()
    finally:
        stop_process(server)
    found = re.search(rb"compiled_steps=(\d+) handed_back=(\d+)", summary)
    assert found is not None, summary.decode()
    return out.decode().splitlines(), int(found[1]), int(found[2])


@pytest.mark.parametrize("seed", [1802, 7, 2026])
def test_compiled_drive_sends_what_the_python_path_sends(processes, run_dir: Path, seed: int) -> None:  # type: ignore[no-untyped-def]
    python_frames, python_steps, _ = run(processes, run_dir, pure=True, seed=seed)
    frames, steps, handed = run(processes, run_dir, pure=False, seed=seed)
    assert python_steps == 0
    assert len(frames) == len(python_frames)
    first = next((k for k, (a, b) in enumerate(zip(frames, python_frames, strict=True)) if a != b), None)
    assert first is None, f"frame {first}: compiled {frames[first]!r}, Python {python_frames[first]!r}"
    print(f"compiled steps {steps}, handed back {handed}")
    assert steps > PERIODS // 2 and handed > 10  # both paths ran, and handed over to each other
    ids = [line.split()[2] for line in frames]
    assert "081" in ids  # the encoder alarm's EMCY (the fault, its reset)
    assert "581" in ids  # the SDO answers
    assert ids.count("181") > PERIODS - 100  # TPDO1 every SYNC while operational
    assert ids.count("101") > PERIODS - 100  # the torque to the mechanics
