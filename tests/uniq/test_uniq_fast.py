"""The UNIQ axis's compiled 8 kHz loops (hil/uniq/_fast.c) against their Python paths, each node a process
on a lock-step bus, bit for bit with the compiled loop and without it (``HIL_PURE_PYTHON=hil.uniq._fast``):

* the card, driven by a scripted amplifier (a timed client of this test) through current and voltage
  control, torques beyond the motor limit, the SEED routine's dropouts, readings that saturate every
  sensor word, the amplifier unpowered, missing for longer than the card waits and sending bad frames,
  two frames in one period: its command frames (with their bus times) and its sensor structure after
  every period;
* the amplifier, on the real plant, driven by a scripted card: commands in every PWM range, both
  directions, braking and the shunt, a gap that trips its watchdog (power off, the phases shorted) and
  the commands that switch it on again, two commands in one period, a bad command and bad shaft frames:
  its sensed and torque frames with their bus times, and its counters."""

from __future__ import annotations

import random
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from uniq_rig import counters, rig

from hil import compiled
from hil.amplifier import CARD_SAMPLE_PERIOD
from hil.memory import DriveMode
from hil.plant.link import SHAFT_ID_BASE, TORQUE_ID_BASE
from hil.uniq.amp_process import WATCHDOG_PERIODS
from hil.uniq.card import AMP_LOST_PERIODS
from hil.uniq.link import (
    COMMAND_ID_BASE,
    SENSED_ID_BASE,
    CommandFlag,
    Sensed,
    command_frame,
    pack_command,
    pack_sensed,
    sensed_frame,
)
from hil.uniq.params import TORQUE_LSB, VELOCITY_LSB

pytestmark = pytest.mark.skipif(compiled.load("hil.uniq._fast") is None or compiled.load("hil._native") is None,
                                reason="hil/uniq/_fast.c or hil/_native.c not built, or HIL_PURE_PYTHON is set")

AXIS = 2
PERIODS = 1200
Step = tuple[dict[str, Any] | None, list[Sensed | str]]  # a dual-port RAM write, then the frames of the period


def script() -> Iterator[Step]:
    rng = random.Random(1802)
    big = 3.0e38  # float32: the frame carries the readings in single precision
    for j in range(PERIODS):
        dpram: dict[str, Any] | None = None
        if j % 97 == 0:
            mode = DriveMode.VOLTAGE if (j // 97) % 3 == 2 else DriveMode.CURRENT
            torque = rng.choice([0.0, 30.0, -60.0, 650.0, -650.0, 0.5, -0.5, rng.uniform(-150, 150)])
            dpram = {"torque_command": round(torque / TORQUE_LSB), "drive_mode": mode,
                     "velocity_command": round(rng.choice([0.0, 0.5, -0.5, rng.uniform(-3, 3)]) / VELOCITY_LSB)}
        frames: list[Sensed | str] = []
        if j < 3 or 400 <= j < 400 + AMP_LOST_PERIODS + 4 or rng.random() < 0.02:
            pass  # no reading this period: the card samples on its own grid
        elif rng.random() < 0.02:
            frames.append("bad")
        else:
            scale = rng.choice([1.0, -1.0])
            if rng.random() < 0.03:  # every word saturated
                reading = Sensed(scale * 1e6, scale * 3e3, scale * big, scale * big, scale * big, scale * big,
                                 scale * big, scale > 0)
            else:
                reading = Sensed(rng.uniform(-1e4, 1e4), rng.uniform(-400, 400), rng.uniform(-35, 35),
                                 rng.uniform(0, 100), rng.uniform(-40, 40), rng.uniform(15, 110), rng.uniform(-2, 2),
                                 rng.random() < 0.95, rng.uniform(-35, 35))
            frames.append(reading)
            if rng.random() < 0.02:
                frames.append("bad")  # two in one period: the compiled loop hands it to the Python path
        yield dpram, frames


def run_card(run_dir: Path, prefix: str, env: dict[str, str]) -> tuple[list[tuple[int, bytes]], list[tuple[Any, ...]],
                                                                    dict[str, float]]:
    """The card's command frames (bus ns, data) and its sensor structure at every period of the script."""
    commands: list[tuple[int, bytes]] = []
    records: list[tuple[Any, ...]] = []
    with rig(run_dir, prefix) as r:
        amp = can.Bus(interface="hil", channel=f"{r.name}/amp", timed=True,
                      can_filters=[{"can_id": COMMAND_ID_BASE + AXIS, "can_mask": 0x7FF}])
        try:
            r.card(AXIS, (PERIODS + 20) * CARD_SAMPLE_PERIOD, env=env)
            window = r.mem.card(AXIS - 1)
            sensed = sensed_frame(AXIS)
            bad = can.Message(arbitration_id=SENSED_ID_BASE + AXIS, data=bytes(8), is_extended_id=False,
                              channel="amp")
            r.release()
            for j, (dpram, frames) in enumerate(script()):
                while (msg := amp.recv_until(j * CARD_SAMPLE_PERIOD)) is not None:
                    commands.append((round(msg.timestamp * 1e9), bytes(msg.data)))
                records.append(tuple(window.sensors.read()))
                if dpram is not None:
                    window.dpram.write(**dpram)
                for frame in frames:
                    if frame == "bad":
                        amp.send(bad)
                    else:
                        assert isinstance(frame, Sensed)
                        pack_sensed(sensed, frame)
                        amp.send(sensed)
        finally:
            amp.shutdown()
        lines = r.finish()
    return commands, records, counters(lines[f"uniq{AXIS}"])


def test_the_compiled_card_loop_gives_the_python_paths_frames_and_sensor_words(run_dir: Path) -> None:
    fast = run_card(run_dir, "uqfc", {})
    slow = run_card(run_dir, "uqfp", {compiled.PURE_PYTHON_ENV: "hil.uniq._fast"})
    assert slow[2]["compiled"] == 0 and fast[2]["compiled"] > PERIODS // 2, (fast[2], slow[2])
    assert fast[2]["bad_frames"] == slow[2]["bad_frames"] > 10 and fast[2]["dropouts"] == slow[2]["dropouts"] > 10
    assert fast[2]["torque_limits"] == slow[2]["torque_limits"] > 10
    assert fast[2]["amp_missing"] == slow[2]["amp_missing"] > AMP_LOST_PERIODS
    assert len(fast[0]) > PERIODS - 20 and fast[0] == slow[0]
    assert fast[1] == slow[1]
    same = {k: v for k, v in fast[2].items() if k not in ("compiled", "compute_s") and not k.startswith("loop")}
    assert same == {k: v for k, v in slow[2].items() if k in same}


def amp_script() -> Iterator[list[tuple[int, int, int] | str]]:
    """Per card period: the commands the scripted card answers the sensed frame with (count, flags,
    resolver word), or "bad" (a command too short), "nan" / "short" (a bad shaft frame to the amplifier)."""
    rng = random.Random(1803)
    flags = [0, int(CommandFlag.REVERSE), int(CommandFlag.REGEN | CommandFlag.SHUNT),
             int(CommandFlag.REVERSE | CommandFlag.REGEN), int(CommandFlag.REGEN)]
    for j in range(PERIODS):
        if 300 <= j < 300 + WATCHDOG_PERIODS + 5:
            yield []  # the card silent: the watchdog switches the power off; the next command on again
            continue
        out: list[tuple[int, int, int] | str] = [(rng.choice([0, 1, 24, 128, 254, 255, rng.randrange(256)]),
                                                  rng.choice(flags), rng.randrange(1 << 16))]
        if rng.random() < 0.02:
            out.append((rng.randrange(256), 0, rng.randrange(1 << 16)))  # two in one period: the later counts
        if rng.random() < 0.01:
            out.append(rng.choice(["bad", "nan", "short"]))
        yield out


def run_amp(run_dir: Path, prefix: str, env: dict[str, str]) -> tuple[list[tuple[int, int, bytes]], dict[str, float]]:
    """The amplifier's sensed and torque frames (bus ns, id, data) over the script, and its counters."""
    frames: list[tuple[int, int, bytes]] = []
    duration = PERIODS * CARD_SAMPLE_PERIOD
    with rig(run_dir, prefix) as r:
        card = can.Bus(interface="hil", channel=f"{r.name}/amp", timed=True, extra_segments="mech",
                       can_filters=[{"can_id": SENSED_ID_BASE + AXIS, "can_mask": 0x7FF},
                                    {"can_id": TORQUE_ID_BASE + AXIS, "can_mask": 0x7FF}])
        try:
            r.plant(str(AXIS), duration=duration + 0.002)
            r.amp(AXIS, duration, env=env)
            command = command_frame(AXIS)
            bad = can.Message(arbitration_id=COMMAND_ID_BASE + AXIS, data=b"\x01", is_extended_id=False, channel="amp")
            nan = can.Message(arbitration_id=SHAFT_ID_BASE + AXIS, data=bytes(8) + b"\x00" * 6 + b"\xf8\x7f",
                              is_extended_id=False, channel="mech")  # velocity NaN
            short = can.Message(arbitration_id=SHAFT_ID_BASE + AXIS, data=bytes(8), is_extended_id=False,
                                channel="mech")
            r.release()
            for out in amp_script():
                while (msg := card.recv(timeout=1.0)) is not None:  # until this period's sensed frame
                    frames.append((round(msg.timestamp * 1e9), msg.arbitration_id, bytes(msg.data)))
                    if msg.arbitration_id == SENSED_ID_BASE + AXIS:
                        break
                else:
                    break
                for item in out:
                    if isinstance(item, tuple):
                        pack_command(command, *item)
                        card.send(command)
                    else:
                        card.send({"bad": bad, "nan": nan, "short": short}[item])
        finally:
            card.shutdown()
        lines = r.finish()
    return frames, counters(lines[f"amp{AXIS}"])


def test_the_compiled_amplifier_loop_gives_the_python_paths_frames_and_counters(run_dir: Path) -> None:
    fast = run_amp(run_dir, "uqfa", {})
    slow = run_amp(run_dir, "uqfq", {compiled.PURE_PYTHON_ENV: "hil.uniq._fast"})
    assert slow[1]["compiled"] == 0 and fast[1]["compiled"] > PERIODS // 2, (fast[1], slow[1])
    assert fast[1]["power_offs"] == slow[1]["power_offs"] == 1
    assert fast[1]["bad_frames"] == slow[1]["bad_frames"] > 3
    assert len(fast[0]) > PERIODS and fast[0] == slow[0]
    same = {k: v for k, v in fast[1].items() if k != "compiled" and not k.startswith("loop")}
    assert same == {k: v for k, v in slow[1].items() if k in same}
