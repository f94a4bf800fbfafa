"""The drive's power section, once per SYNC: encoder feedback, the speed and current loops, the torque.

:class:`Amplifier` holds the physics state (motor current, speed-loop integral, the last shaft state)
and runs three of the SYNC's phases for :class:`~hil.servo_drive.node.DriveNode`:

* :meth:`Amplifier.sense`: latch the shaft state from the :class:`~hil.servo_drive.link.ShaftLink`,
  update encoder counts, velocity and the speed-monitor voltage;
* :meth:`Amplifier.control`: the speed loop (PI with conditional integration, speed modes and quick
  stop), the current limit and the first-order current loop;
* :meth:`Amplifier.actuate`: the motor torque Kt*i to the link, or the brake with the power stage off
  (the amplifier shorts the motor phases, seed 002 §3.5); torque, current and current-monitor actual
  values.

Each phase reads and writes the store's value dict with prebuilt keys and returns the alarms it finds
as bits of :data:`~hil.servo_drive.alarms.ALARM_BIT` (encoder, over-speed, over-current, following
error). The node owns the state machine, the alarms and the statusword.
"""

from __future__ import annotations

import math
from math import isfinite

from hil.canopen.od import Value
from hil.servo_drive import objects as o
from hil.servo_drive.alarms import BIT_ENCODER, BIT_FOLLOWING_ERROR, BIT_OVER_CURRENT, BIT_OVER_SPEED
from hil.servo_drive.link import ShaftLink
from hil.servo_drive.objects import (
    K_CURRENT_ACTUAL,
    K_CURRENT_MONITOR,
    K_ENCODER_COUNTER,
    K_POSITION_ACTUAL,
    K_SPEED_MONITOR,
    K_TORQUE_ACTUAL,
    K_VELOCITY_ACTUAL,
)
from hil.servo_drive.params import DriveParams

TWO_PI = 2.0 * math.pi
RPM_PER_RAD_S = 60.0 / TWO_PI
#: s without a new shaft state (after there was one) before the encoder alarm: the plant is gone. Far
#: above a paced system's longest stall seen (RT throttling, ~75 ms), far below a restart (seconds).
SHAFT_LOST_AFTER = 0.2
I16_MIN, I16_MAX = -(1 << 15), (1 << 15) - 1
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
MONITOR_MAX = o.MONITOR_LIMIT_MV
Values = dict[tuple[int, int], Value]


class Amplifier:
    """The motor current, the speed loop and the encoder of one drive, advanced once per SYNC."""

    def __init__(self, link: ShaftLink) -> None:
        self.link = link
        self.p = DriveParams()
        self.dt = 0.0
        self._alpha = 0.0
        self._counts_per_rev = 0
        self._shaft_lost_syncs = 1
        self.reset()

    def reset(self) -> None:
        """The state at power on (and at a reset application)."""
        self.current = 0.0  # A
        self.current_command = 0.0  # A
        self.speed_command = 0.0  # rpm
        self.integral = 0.0  # A: the speed loop's integral term
        self.limited = False  # a speed or current limit was active at the last SYNC
        self.velocity_rpm = 0.0
        self.last_angle = 0.0  # rad, motor side: the last finite shaft angle
        self.following_count = 0  # SYNCs the speed deviation has exceeded its threshold
        self.position_shift = 0  # counts: 0x6064 = encoder counts + this (homing sets it; 0x2103 stays raw)

    def configure(self, p: DriveParams, dt: float) -> None:
        """Take the parameters and the SYNC period ``dt`` [s] (after a parameter write)."""
        self.p = p
        self.dt = dt
        self._shaft_lost_syncs = max(1, round(SHAFT_LOST_AFTER / dt)) if dt > 0 else 1
        self._alpha = 1.0 - math.exp(-TWO_PI * p.current_bandwidth * dt)
        self._counts_per_rev = p.counts_per_rev

    def power_off(self) -> None:
        """The power stage is off: no current, the speed loop's integral cleared."""
        self.current = 0.0
        self.integral = 0.0

    def sense(self, values: Values) -> tuple[int, float]:
        """Latch the shaft state: encoder counts, velocity, speed monitor; encoder and over-speed alarms.
        Returns (alarm bits, velocity [rpm])."""
        p = self.p
        found = 0
        link = self.link
        shaft = link.latest_values()
        if link.quiet >= self._shaft_lost_syncs:  # link.lost(): inline, once per SYNC
            found = BIT_ENCODER  # frozen feedback: the mechanics (plant) went away
        elif shaft is not None:
            angle, velocity = shaft
            if isfinite(angle) and isfinite(velocity):
                self.last_angle = angle
                self.velocity_rpm = velocity * RPM_PER_RAD_S
            else:
                found = BIT_ENCODER
        velocity = self.velocity_rpm
        counts = math.floor(self.last_angle / TWO_PI * self._counts_per_rev)
        values[K_POSITION_ACTUAL] = ((counts + self.position_shift + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
        values[K_ENCODER_COUNTER] = counts & (o.COUNTER_MODULUS - 1)
        # each clamp to the object's range written out as `hi if v > hi else lo if v < lo else v`, here and
        # in actuate: four per SYNC, a Python call each as a function
        v = round(velocity)
        values[K_VELOCITY_ACTUAL] = I32_MAX if v > I32_MAX else I32_MIN if v < I32_MIN else v
        v = round(velocity * p.speed_monitor_scale * 1000.0)
        values[K_SPEED_MONITOR] = MONITOR_MAX if v > MONITOR_MAX else -MONITOR_MAX if v < -MONITOR_MAX else v
        if abs(velocity) > p.overspeed_threshold:
            found |= BIT_OVER_SPEED
        return found, velocity

    def control(self, powered: bool, velocity: float, speed_target: float | None, current_target: float,
                following: bool) -> int:
        """The speed loop (when ``speed_target`` [rpm] is given), the current limit and the first-order
        current loop towards ``current_target`` [A]; with ``following`` the speed deviation is watched.
        Returns the over-current and following-error alarm bits."""
        p = self.p
        found = 0
        self.limited = False
        if powered:
            if speed_target is not None:
                if abs(speed_target) > p.max_speed:
                    speed_target = math.copysign(p.max_speed, speed_target)
                    self.limited = True
                error = (speed_target - velocity) / RPM_PER_RAD_S
                current_target = p.speed_kp * error + self.integral
                if abs(current_target) < p.peak_current:  # conditional integration: no windup
                    self.integral += p.speed_ki * error * self.dt
                    self.integral = max(-p.peak_current, min(p.peak_current, self.integral))
            if abs(current_target) > p.peak_current:
                current_target = math.copysign(p.peak_current, current_target)
                self.limited = True
            self.current += (current_target - self.current) * self._alpha
        else:
            current_target = 0.0
            self.current = 0.0
        self.current_command = current_target
        self.speed_command = 0.0 if speed_target is None else speed_target
        if abs(self.current) > p.overcurrent_threshold:
            found |= BIT_OVER_CURRENT
        if following and speed_target is not None:
            if abs(speed_target - velocity) > p.following_error_threshold:
                self.following_count += 1
                if self.following_count >= p.following_error_time:
                    found |= BIT_FOLLOWING_ERROR
            else:
                self.following_count = 0
        else:
            self.following_count = 0
        return found

    def actuate(self, powered: bool, values: Values) -> None:
        """The motor torque Kt*i to the shaft link, or with the power stage off the amplifier's brake
        (phases shorted); torque, current and current-monitor actual values."""
        p = self.p
        current = self.current
        if powered:
            self.link.send_torque(p.torque_constant * current, self.dt)
        else:
            self.link.send_brake(self.dt)
        v = round(current / (p.rated_current or 1.0) * 1000.0)
        per_mille = I16_MAX if v > I16_MAX else I16_MIN if v < I16_MIN else v
        values[K_TORQUE_ACTUAL] = per_mille
        values[K_CURRENT_ACTUAL] = per_mille
        v = round(current * 1000.0)
        values[K_CURRENT_MONITOR] = I16_MAX if v > I16_MAX else I16_MIN if v < I16_MIN else v
