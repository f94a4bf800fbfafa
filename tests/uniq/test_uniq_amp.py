"""The UNIQ amplifier (``hil amp``) as a real process on a lock-step bus with the real plant
(tests/uniq/uniq_rig.py): without commands from a card it switches its power off and its shorted phases
brake the axis (seed 002 §3.5)."""

from __future__ import annotations

from pathlib import Path

import can
from uniq_rig import counters, rig

from hil.amplifier import MotorParams
from hil.plant.link import SHAFT_ID_BASE, TORQUE_ID_BASE, TORQUE_LAYOUT

ELBOW = 3


def test_an_amplifier_without_commands_shorts_its_phases_a_dynamic_brake(run_dir: Path) -> None:
    """No card: after the watchdog the power goes off and the back-EMF of the falling elbow (forearm
    horizontal) drives the braking current: torque frames opposing the motion, -ke^2 w / 2R."""
    motor = MotorParams()
    damping = motor.ke ** 2 / motor.loop_resistance  # N*m s/rad, motor side
    with rig(run_dir, "uqb") as r, can.Bus(interface="hil", channel=f"{r.name}/mech") as listener:
        r.plant(str(ELBOW), initial="0,-1.5707963,1.5707963", duration=0.3)
        r.amp(ELBOW, 0.3)
        r.release()
        lines = r.finish()
        frames = []
        while (msg := listener.recv(timeout=0.5)) is not None:
            frames.append(msg)
    amp = counters(lines[f"amp{ELBOW}"])
    assert amp["power_offs"] == 1 and amp["commands"] == 0, amp
    velocity: float | None = None
    pairs = []
    for msg in frames:  # every torque frame with the shaft state the amplifier had (the one before it)
        if msg.arbitration_id == SHAFT_ID_BASE + ELBOW:
            velocity = TORQUE_LAYOUT.unpack_from(msg.data, 8)[0]
        elif msg.arbitration_id == TORQUE_ID_BASE + ELBOW and velocity is not None:
            pairs.append((velocity, TORQUE_LAYOUT.unpack(msg.data)[0]))
    # after the first tens of ms (the fall accelerating: the period's mean speed is not its start's) the
    # elbow sinks at the constant speed where the braking torque holds gravity
    settled = pairs[50:]
    assert len(settled) > 200 and all(abs(w) > 1.0 for w, _ in settled), pairs[::20]  # rad/s at the motor
    for w, t in settled:
        assert t * w < 0 and abs(-t / w - damping) < 0.01 * damping, (w, t, damping)
