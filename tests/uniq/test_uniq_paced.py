"""The UNIQ axis's compiled 8 kHz loops (hil/uniq/_fast.c) on a paced bus, where the bus clock is the wall
clock: the seed 002 system run paced with one axis, its amplifier's and card's periods in C, waiting with
hil._native's ``wait_wall`` and writing each frame as its period has it. A paced run is not repeatable frame
for frame (tests/uniq/test_uniq_fast.py holds the loops to their Python paths bit for bit in lock-step), so it
is held to what the axis must do: a dual-port torque turns the waist; a card stopped for up to 12 card
periods finds its amplifier's frames waiting, takes them one period each and goes on, with no node lost
and three quarters of the periods at least taken in C (the start and the catching up are the Python
path's where the loop hands a period back)."""

from __future__ import annotations

import dataclasses
import os
import signal
import time
from pathlib import Path

import pytest
from support import unique_name, wait_for
from uniq_rig import counters

from hil import compiled
from hil.host.launcher import Launcher
from hil.host.system import TimeMode, load_system
from hil.memory import DriveMode
from hil.uniq.params import TORQUE_LSB

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600), pytest.mark.skipif(
    compiled.load("hil.uniq._fast") is None or compiled.load("hil._native") is None,
    reason="hil/uniq/_fast.c or hil/_native.c not built, or HIL_PURE_PYTHON is set")]

TORQUE = 40.0  # N*m at the waist: it turns (no gravity on the waist)
STOPPED = (0.0005, 0.001, 0.0015)  # s card 1 is stopped (SIGSTOP), once each: 4 to 12 card periods
WAIT = 120.0  # s of wall time, a limit for a loaded machine


def summary(log: str, node: str) -> dict[str, float]:
    """The counters of a node's closing line (``amp axis 1: periods=... compiled=...``)."""
    lines = [line for line in log.splitlines() if line.startswith(node)]
    assert lines, f"no summary line of {node!r} in its log:\n{log[-2000:]}"
    return counters(lines[-1])


def test_paced_compiled_uniq_loops_turn_the_waist_and_catch_up(run_dir: Path) -> None:
    base = load_system("uniq", name=unique_name("uqpaced"))
    system = dataclasses.replace(base, time_mode=TimeMode.PACED, vme=None, axes=base.axes[:1])
    launcher = Launcher(system, with_cards=True)
    try:
        launcher.start()
        assert launcher.memory is not None
        sensors = launcher.memory.card(0).sensors
        launcher.memory.card(0).dpram.write(torque_command=round(TORQUE / TORQUE_LSB), drive_mode=DriveMode.CURRENT)
        wait_for(lambda: sensors.read().phys.coarse_resolver > 0.001, WAIT, "the waist turning")
        card = launcher.node("uniq1").proc
        assert card is not None
        for stopped in STOPPED:  # its amplifier's sensed frames wait in its ring meanwhile
            seq = sensors.read().seq
            os.kill(card.pid, signal.SIGSTOP)
            time.sleep(stopped)
            os.kill(card.pid, signal.SIGCONT)
            wait_for(lambda: sensors.read().seq > seq + 800, WAIT, "card 1 sampling again")  # noqa: B023
        seq = sensors.read().seq
        wait_for(lambda: sensors.read().seq > seq + 4000, WAIT, "half a second more of card periods")
        gone = [n.name for n in launcher.nodes if n.proc is None or n.proc.poll() is not None]
        assert not gone, f"{gone} ended after card 1 caught up"
    finally:
        launcher.stop()
    logs = {name: (run_dir / f"{system.name}.{name}.log").read_text(errors="replace") for name in ("amp1", "uniq1")}
    for log in logs.values():
        assert "overrun" not in log and "disconnected" not in log, log[-2000:]
    amp, card = summary(logs["amp1"], "amp axis 1"), summary(logs["uniq1"], "uniq card axis 1")
    assert amp["compiled"] > 2000 and amp["compiled"] > 0.75 * amp["periods"], amp
    assert card["compiled"] > 2000 and card["compiled"] > 0.75 * card["samples"], card
