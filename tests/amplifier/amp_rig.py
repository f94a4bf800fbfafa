"""The component rig of tests/amplifier: one amplifier, one card routine, the elbow as a one-joint load.

In process and deterministic: each card sample (125 µs) reads the amplifier's sensors, runs the
routine, latches its PWM command, then the amplifier and the load advance one sample. The elbow's
inertia, gravity and friction are read from the UNIQ plant's declaration (hil.plant.uniq) with the
shoulder held horizontal, and the dual-port word scales from hil.memory.layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_models.uniq_current import CurrentLoop, CurrentLoopParams, PwmCommand
from firmware_models.uniq_voltage import RegenRoutine, VoltageLoop, VoltageLoopParams
from hil.amplifier import CARD_SAMPLE_PERIOD, GEAR_RATIO, MotorParams, PwmAmplifier
from hil.memory.addrmap import derive
from hil.memory.layout import DPRAM, SENSORS
from hil.plant.uniq import UNIQ_AXES, UniqParams

_DPRAM = derive(DPRAM)
TORQUE_LSB = _DPRAM.field("torque_command").meta.scale  # N·m per dual-port word
VELOCITY_LSB = _DPRAM.field("velocity_command").meta.scale  # rad/s per dual-port word
RESOLVER_LSB = derive(SENSORS).field("motor_resolver").meta.scale  # rad per resolver count
ELBOW = UNIQ_AXES[2]
T = CARD_SAMPLE_PERIOD


def current_loop(motor: MotorParams, **overrides: float) -> CurrentLoop:
    """The §5.1 current loop tuned for the motor: zero on the electrical pole, back-EMF fed forward."""
    r, l2 = motor.loop_resistance, 2.0 * motor.inductance
    kp = overrides.pop("kp", 0.5)
    values = {"kp": kp, "ki": kp * r / l2, "integral_limit": 80.0, "ke": motor.ke, "kt": motor.ke,
              "gear": GEAR_RATIO, "tau_limit": motor.torque_limit * GEAR_RATIO, "v_bus": 80.0,
              "adc_range": 32.0} | overrides
    return CurrentLoop(CurrentLoopParams(**values))


def voltage_loop(motor: MotorParams, routine: RegenRoutine) -> VoltageLoop:
    return VoltageLoop(VoltageLoopParams.from_motor(
        ke=motor.ke, resistance_loop=motor.loop_resistance, kt=motor.ke, v_bus=80.0, gear=GEAR_RATIO,
        torque_lsb=TORQUE_LSB, velocity_lsb=VELOCITY_LSB, tau_limit=motor.torque_limit * GEAR_RATIO,
        routine=routine))


@dataclass
class ElbowLoad:
    """The elbow joint, shoulder horizontal: q = 0 is the forearm horizontal (full gravity torque)."""

    q: float = 0.0  # rad, joint
    w: float = 0.0  # rad/s, joint
    locked: bool = False
    inertia: float = field(init=False)
    gravity: float = field(init=False)

    def __post_init__(self) -> None:
        p = UniqParams()
        self.inertia = p.m3 * p.Lc3**2 + p.I3t + p.payload * p.L3**2 + ELBOW.rotor_inertia * GEAR_RATIO**2
        self.gravity = p.gravity * (p.m3 * p.Lc3 + p.payload * p.L3)

    def step(self, motor_torque: float, dt: float) -> None:
        if self.locked:
            return
        friction = ELBOW.viscous * self.w + ELBOW.coulomb * math.tanh(self.w / ELBOW.coulomb_velocity)
        acc = (GEAR_RATIO * motor_torque - self.gravity * math.cos(self.q) - friction) / self.inertia
        self.w += acc * dt
        self.q += self.w * dt

    @property
    def motor_angle(self) -> float:
        return self.q * GEAR_RATIO

    @property
    def motor_velocity(self) -> float:
        return self.w * GEAR_RATIO


@dataclass
class Sample:
    reading: float  # A, what the card's A/D read
    mean_current: float  # A, the true current averaged over the following 125 µs
    count: int
    torque: float  # N·m motor, mean over the sample
    command: PwmCommand


class Rig:
    def __init__(self, amp: PwmAmplifier, load: ElbowLoad, *, shunt: bool | None = None) -> None:
        self.amp, self.load = amp, load
        self.shunt = shunt  # None: the load resistors follow the routine's regen flag

    def resolver(self) -> float:
        """The motor resolver's reading (16 bits per revolution)."""
        return math.floor((self.load.motor_angle % (2.0 * math.pi)) / RESOLVER_LSB) * RESOLVER_LSB

    def _advance(self, cmd: PwmCommand, reading: float) -> Sample:
        amp, load = self.amp, self.load
        amp.command(cmd.count, cmd.reverse, self.resolver(), cmd.regen, self.shunt)
        torque = amp.advance(T, load.motor_angle, load.motor_velocity)
        load.step(torque, T)
        return Sample(reading, amp.mean_current, cmd.count, torque, cmd)

    def step_current(self, loop: CurrentLoop, torque_command: float) -> Sample:
        cmd = loop.step(torque_command, self.amp.current, self.load.motor_velocity)
        return self._advance(cmd, loop.last_reading)

    def step_voltage(self, loop: VoltageLoop, torque_word: int, velocity_word: int) -> Sample:
        cmd = loop.step(torque_word, velocity_word)
        return self._advance(cmd, self.amp.current)
