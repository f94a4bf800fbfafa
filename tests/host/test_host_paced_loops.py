"""The compiled loops on a paced bus, where the bus clock is the wall clock: the 4-axis SCARA run paced with
the steady states of its cards, drives, plant and SYNC producer in C (hil/_native.c ``wait_wall`` and
``ticks_wall``), and the same run with ``HIL_PURE_PYTHON`` naming those loops. A paced run is not repeatable
frame for frame (nor, on a loaded machine, sample for sample), so each run is held to what the system must do:
with the servos on, the stepped joints come within a fifth of their steps and the others stay where they
were; the compiled run took most of its samples in C, the Python run none."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
from support import unique_name

from hil import compiled
from hil.host.session import Host
from hil.host.system import TimeMode, load_system

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600), pytest.mark.skipif(
    compiled.load("hil.joint_card._loop") is None or compiled.load("hil.servo_drive._loop") is None
    or compiled.load("hil.plant._loop") is None or compiled.load("hil._native") is None,
    reason="the compiled loops or hil/_native.c not built, or HIL_PURE_PYTHON is set")]

LOOPS = "hil.joint_card._loop,hil.servo_drive._loop,hil.plant._loop"
STEP = {1: 0.2, 2: -0.15}  # rad, joints 1 and 2; 3 and 4 hold
STEP_TIME = 1.5  # s: about five of the default PD's time constants
HELD = 0.01  # rad a joint not stepped may move
SERVO_TIMEOUT = 30.0  # s of bus time, the wall's here: the Python path starts slowly on a loaded machine


def scenario(run_dir: Path, tag: str) -> tuple[dict[str, np.ndarray], str]:
    """(the host's log of the step, the nodes' logs)"""
    system = dataclasses.replace(load_system("scara", name=unique_name(f"pl{tag}")), time_mode=TimeMode.PACED)
    with Host.up(system) as host:
        host.servo_on(timeout=SERVO_TIMEOUT)
        host.run(0.3)
        host.start_log()
        host.step(STEP, STEP_TIME)
        log = host.stop_log()
        signals = {name: np.asarray(column) for name, column in log.columns().items()}
    logs = "".join(p.read_text() for p in sorted(run_dir.glob(f"{system.name}.*.log")))
    return signals, logs


def moved(signals: dict[str, np.ndarray], joint: int) -> float:
    position = signals[f"position{joint}"]
    return float(np.median(position[-50:]) - np.median(position[:20]))


def test_paced_compiled_loops_do_what_the_python_paths_do(run_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HIL_PURE_PYTHON", LOOPS)
    python_signals, python_logs = scenario(run_dir, "p")
    monkeypatch.delenv("HIL_PURE_PYTHON")
    signals, logs = scenario(run_dir, "c")
    for run, sig in (("compiled", signals), ("Python", python_signals)):
        for joint in (1, 2, 3, 4):
            target = STEP.get(joint, 0.0)
            went = moved(sig, joint)
            room = 0.2 * abs(target) if target else HELD  # the run's stalls (a loaded machine) slow the step
            assert abs(went - target) < room, f"{run}: joint {joint} moved {went:+.4f} rad, the step {target:+}"
    compiled_samples = [int(n) for n in re.findall(r"compiled_samples=(\d+)", logs)]
    compiled_steps = [int(n) for n in re.findall(r"compiled_steps=(\d+)", logs)]
    compiled_periods = [int(n) for n in re.findall(r"compiled_periods=(\d+)", logs)]
    assert len(compiled_samples) == 4 and min(compiled_samples) > 500, logs[-3000:]
    assert len(compiled_steps) == 4 and min(compiled_steps) > 500, logs[-3000:]
    assert len(compiled_periods) == 1 and compiled_periods[0] > 500, logs[-3000:]
    assert re.findall(r"compiled_samples=(\d+)", python_logs) == ["0"] * 4
    assert re.findall(r"compiled_steps=(\d+)", python_logs) == ["0"] * 4
