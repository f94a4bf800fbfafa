"""Seed 002's findings measured on the running processes (amplifier, card, plant; tests/uniq/uniq_rig.py).

§5.1, Fig. 4: the card reads the current at 8.0 kHz, one instant of a current that swings within each
64 µs PWM period, 1.953125 periods apart: its readings misrepresent the true current (the mean over the
sample, which the amplifier's frame carries for tools) by the order of the ripple. The ripple is derived
here from the duty the card actually commanded, D (1 - D) V T_pwm / L of the pair, whose sawtooth read at
an unrelated phase is off by its peak-to-peak over sqrt(12) in rms.
"""

from __future__ import annotations

import math
from pathlib import Path

import can
from uniq_rig import rig

from firmware_models.uniq_current import PWM_MAX
from hil.amplifier import BusParams, MotorParams
from hil.memory import DriveMode
from hil.uniq.link import parse_command, parse_sensed
from hil.uniq.params import ADC_RANGE, TORQUE_LSB

ELBOW = 3


def test_the_8khz_current_reading_misrepresents_the_true_current_by_the_ripple(run_dir: Path) -> None:
    with rig(run_dir, "uqf") as r, can.Bus(interface="hil", channel=f"{r.name}/amp") as listener:
        r.mem.card(ELBOW - 1).dpram.write(torque_command=round(100.0 / TORQUE_LSB), drive_mode=DriveMode.CURRENT)
        r.plant(str(ELBOW), duration=0.1)
        r.amp(ELBOW, 0.1)
        r.card(ELBOW, 0.1)
        r.release()
        r.finish()
        sensed, commands = [], []
        while (msg := listener.recv(timeout=0.5)) is not None:
            if (s := parse_sensed(msg, ELBOW)) is not None:
                sensed.append(s)
            elif (c := parse_command(msg, ELBOW)) is not None:
                commands.append(c)
    # the second half: the elbow swinging up, the back-EMF lifting the duty into mid-range
    half = len(sensed) // 2
    errors = [a.current - b.mean_current for a, b in zip(sensed[half:], sensed[half + 1:], strict=False)]
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    duty = sum(c[0] for c in commands[half:]) / len(commands[half:]) / PWM_MAX
    motor, bus = MotorParams(), BusParams()
    ripple_pp = duty * (1 - duty) * bus.supply_voltage / bus.pwm_frequency / (2 * motor.inductance)
    mean = sum(s.mean_current for s in sensed[half:]) / (len(sensed) - half)
    assert 0.15 < duty < 0.85 and len(errors) > 300, (duty, len(errors))
    assert 0.5 < rms / (ripple_pp / math.sqrt(12)) < 2.0, (rms, ripple_pp)
    # of the order of the current itself, and far above the A/D's resolution (62.5 mA)
    assert rms > 0.5 * mean and rms > 10 * (2 * ADC_RANGE / 1024), (rms, mean)
