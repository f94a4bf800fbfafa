"""The cards', drives' and plant's compiled loops (hil/joint_card/_loop.c, hil/servo_drive/_loop.c,
hil/plant/_loop.c) against their Python paths, in the whole 4-axis SCARA system in lock-step time: one
scenario run with the compiled loops and with ``HIL_PURE_PYTHON`` naming the three. The scenario moves the
loops in and out of their steady state: the servo on with the host not draining the logs (the rings fill), a
logged step of two joints, new models downloaded into two cards while their servos are on (the switch at a
sample boundary; a PID, which the loop runs as its compiled twin, and, the servo off for it, a scheduled PD,
whose Python step it calls) and a step on the second, one axis's servo off and on again (its drive's brake
frames: the plant brakes the joint, then releases it). Every frame on the bus (recorded by ``hil bus record``,
with its bus time) and every signal the host logged are the same; the compiled run took most samples in C."""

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

pytestmark = [pytest.mark.slow, pytest.mark.skipif(
    compiled.load("hil.joint_card._loop") is None or compiled.load("hil.servo_drive._loop") is None
    or compiled.load("hil.plant._loop") is None or compiled.load("hil._native") is None,
    reason="the compiled loops or hil/_native.c not built, or HIL_PURE_PYTHON is set")]

LOOPS = "hil.joint_card._loop,hil.servo_drive._loop,hil.plant._loop"


def scenario(run_dir: Path, tag: str) -> tuple[list[list[str]], dict[str, np.ndarray], str]:
    """(the recorded frames without their channel, the host's log, the nodes' logs)"""
    system = dataclasses.replace(load_system("scara", name=unique_name(f"cc{tag}")), time_mode=TimeMode.LOCKSTEP)
    record = run_dir / f"{system.name}.can.log"
    with Host.up(system, record=record) as host:
        host.servo_on()
        host.run(0.3)  # nobody drains the cards' logs: their rings fill and entries are dropped
        host.start_log()
        host.step({1: 0.2, 2: -0.15}, 0.4)
        host.download(1, "pid", {"kp": 6.0, "kd": 2.0, "ki": 3.0, "i_limit": 0.02, "u_max": 10.0})
        # a model without a compiled twin (the loop calls its Python step), and without bumpless transfer
        host.servo_off([2])
        host.download(2, "pd_sched", {"kp_hi": 3.0, "kd_hi": 0.8, "kp_lo": 2.0, "kd_lo": 0.6, "v_tol": 0.05,
                                      "u_max": 10.0})
        host.servo_on([2])
        host.run(0.2)
        host.step({2: 0.1}, 0.2)
        host.servo_off([3])
        host.run(0.1)
        host.servo_on([3])
        host.run(0.2)
        log = host.stop_log()
        signals = {name: np.asarray(column) for name, column in log.columns().items()}
    frames = [line.split()[::2] for line in record.read_text().splitlines()]
    logs = "".join(p.read_text() for p in sorted(run_dir.glob(f"{system.name}.*.log")) if p != record)
    return frames, signals, logs


def test_compiled_loops_run_what_the_python_paths_run(run_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HIL_PURE_PYTHON", LOOPS)
    python_frames, python_signals, python_logs = scenario(run_dir, "p")
    monkeypatch.delenv("HIL_PURE_PYTHON")
    frames, signals, logs = scenario(run_dir, "c")
    assert len(frames) == len(python_frames) > 10_000
    first = next((k for k, (a, b) in enumerate(zip(frames, python_frames, strict=True)) if a != b), None)
    assert first is None, f"frame {first}: compiled {frames[first]}, Python {python_frames[first]}"
    assert signals.keys() == python_signals.keys() and signals
    assert all(np.array_equal(signals[k], python_signals[k]) for k in signals)
    compiled_samples = [int(n) for n in re.findall(r"compiled_samples=(\d+)", logs)]
    compiled_steps = [int(n) for n in re.findall(r"compiled_steps=(\d+)", logs)]
    assert len(compiled_samples) == 4 and min(compiled_samples) > 600, logs[-3000:]
    assert len(compiled_steps) == 4 and min(compiled_steps) > 600
    compiled_periods = [int(n) for n in re.findall(r"compiled_periods=(\d+)", logs)]
    assert len(compiled_periods) == 1 and compiled_periods[0] > 600
    assert re.findall(r"compiled_samples=(\d+)", python_logs) == ["0"] * 4
