"""The compiled loops on a paced bus, where the bus clock is the wall clock: the 4-axis SCARA run paced with
the steady states of its cards, drives, plant and SYNC producer in C (hil/_native.c ``wait_wall`` and
``ticks_wall``). A paced run is not repeatable frame for frame (the lock-step tests compare the loops with their
Python paths bit for bit), so it is held to what the system must do: with the servos on, the stepped joints
come within a fifth of their steps and the others stay where they were; a card stopped for up to 15 samples
catches up and the system goes on; most samples were taken in C."""

from __future__ import annotations

import dataclasses
import os
import re
import signal
import time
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

STEP = {1: 0.2, 2: -0.15}  # rad, joints 1 and 2; 3 and 4 hold
STEP_TIME = 1.5  # s: about five of the default PD's time constants
HELD = 0.01  # rad a joint not stepped may move
STOPPED = (0.006, 0.009, 0.012, 0.015)  # s card 1 is stopped (SIGSTOP), once each, after the step
SERVO_TIMEOUT = 30.0  # s of bus time, the wall's here: room for a loaded machine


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
        # card 1 stopped for 6 to 15 samples: it finds them in its ring and catches up, each sample's RPDO1 out
        # before the next (the compiled loop takes up to 32 frames at once, the Python path more)
        assert host.launcher is not None
        card = next(n.proc for n in host.launcher.nodes if n.name == "card1")
        assert card is not None
        for stopped in STOPPED:
            os.kill(card.pid, signal.SIGSTOP)
            time.sleep(stopped)
            os.kill(card.pid, signal.SIGCONT)
            host.run(0.1)
        gone = [n.name for n in host.launcher.nodes if n.proc is None or n.proc.poll() is not None]
        assert not gone, f"{gone} ended after card 1 caught up"
    logs = "".join(p.read_text() for p in sorted(run_dir.glob(f"{system.name}.*.log")))
    return signals, logs


def moved(signals: dict[str, np.ndarray], joint: int) -> float:
    position = signals[f"position{joint}"]
    return float(np.median(position[-50:]) - np.median(position[:20]))


def test_paced_compiled_loops_follow_a_step_and_catch_up(run_dir: Path) -> None:
    signals, logs = scenario(run_dir, "c")
    for joint in (1, 2, 3, 4):
        target = STEP.get(joint, 0.0)
        went = moved(signals, joint)
        room = 0.2 * abs(target) if target else HELD  # the run's stalls (a loaded machine) slow the step
        assert abs(went - target) < room, f"joint {joint} moved {went:+.4f} rad, the step {target:+}"
    compiled_samples = [int(n) for n in re.findall(r"compiled_samples=(\d+)", logs)]
    compiled_steps = [int(n) for n in re.findall(r"compiled_steps=(\d+)", logs)]
    compiled_periods = [int(n) for n in re.findall(r"compiled_periods=(\d+)", logs)]
    assert len(compiled_samples) == 4 and min(compiled_samples) > 500, logs[-3000:]
    assert len(compiled_steps) == 4 and min(compiled_steps) > 500, logs[-3000:]
    assert len(compiled_periods) == 1 and compiled_periods[0] > 500, logs[-3000:]
