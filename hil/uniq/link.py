"""The card-amplifier link of a UNIQ axis: its frames on the bus's ``NAME/amp`` segment (docs/uniq.md).

Like the mechanical link (:mod:`hil.plant.link`) it is not CANopen traffic: the segment shares the
bus clock, so the exchange is deterministic in lock-step time and visible to tools
(``python -m can.logger -i hil -c NAME/amp``). Every 125 µs card period, at ``t_j = j T``:

* the amplifier sends its **sensed** frame (``SENSED_ID_BASE + axis``): what the card's converters
  read at ``t_j`` (motor resolver angle and velocity, the instantaneous current of the conducting
  pair, bus voltage and mean bus current, motor temperature, the mean motor torque of the last period
  for the strain gauge, and whether the amplifier has power);
* the card answers with its **command** frame (``COMMAND_ID_BASE + axis``): PWM count, direction,
  braking bridge, shunt, and the resolver word it commutates from;
* the amplifier applies the command from ``t_j`` and advances its model to ``t_{j+1}``.

The resolvers sit on the motor and the output shaft, not in the amplifier; the amplifier's frame carries
their angles because the amplifier process is the one that holds the shaft state between the plant's
1 ms frames (it extrapolates it over the card periods, docs/uniq.md).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntFlag

import can

SEGMENT = "amp"
# the link's own vocabulary (not CANopen: a segment of its own), kept off CANopen's function codes so that
# a frame of it is never mistaken for a PDO by a tool that decodes every segment alike
SENSED_ID_BASE = 0x040  # amplifier of axis N -> card N
COMMAND_ID_BASE = 0x0C0  # card N -> amplifier of axis N
MAX_AXES = 0x7F

#: motor angle rad, motor velocity rad/s (doubles: the shaft state as the plant sent it, extrapolated),
#: pair current A, bus voltage V, bus current A, motor temperature degC, motor torque N*m, the pair's true
#: mean current over the last period A (floats), flags, padding to a CAN FD length (48 bytes)
SENSED_LAYOUT = struct.Struct("<ddffffffB7x")
#: PWM count 0..255, flags, motor resolver word (hil.memory.layout SENSORS.motor_resolver's scale)
COMMAND_LAYOUT = struct.Struct("<BBH")


class SensedFlag(IntFlag):
    POWERED = 0x01  # the amplifier has power (off: its phases are shorted)


class CommandFlag(IntFlag):
    REVERSE = 0x01
    REGEN = 0x02  # braking bridge
    SHUNT = 0x04  # the load resistors on the bus


@dataclass(frozen=True, slots=True)
class Sensed:
    angle: float  # rad, motor side
    velocity: float  # rad/s, motor side
    current: float  # A, the conducting pair, instantaneous
    bus_voltage: float  # V
    bus_current: float  # A, mean over the last card period
    temperature: float  # degC
    torque: float  # N*m, motor side, mean over the last card period
    powered: bool
    #: A, the true mean of the pair's current over the last card period: no sensor of the card reads it (its
    #: A/D takes one instant); it is in the frame for tools and tests (the 8 kHz reading against the truth)
    mean_current: float = 0.0


def check_axis(axis: int) -> None:
    if not 1 <= axis <= MAX_AXES:
        raise ValueError(f"axis must be 1..{MAX_AXES}, got {axis}")


def sensed_frame(axis: int, channel: str | None = SEGMENT) -> can.Message:
    """A sensed frame to repack in place each period (:func:`pack_sensed`)."""
    check_axis(axis)
    return can.Message(arbitration_id=SENSED_ID_BASE + axis, is_extended_id=False, is_fd=True,
                       data=bytearray(SENSED_LAYOUT.size), channel=channel)


def pack_sensed(msg: can.Message, s: Sensed) -> None:
    SENSED_LAYOUT.pack_into(msg.data, 0, s.angle, s.velocity, s.current, s.bus_voltage, s.bus_current,
                            s.temperature, s.torque, s.mean_current, SensedFlag.POWERED if s.powered else 0)


def parse_sensed(msg: can.Message, axis: int) -> Sensed | None:
    """The sensed values of axis ``axis``'s frame, None for anything else (a non-finite value too)."""
    if msg.arbitration_id != SENSED_ID_BASE + axis or msg.is_extended_id or len(msg.data) != SENSED_LAYOUT.size:
        return None
    values = SENSED_LAYOUT.unpack(msg.data)
    if not all(math.isfinite(x) for x in values[:-1]):
        return None  # a bad frame: no reading of a real sensor is NaN or infinite
    a, w, i, v, ib, temp, tq, mean, flags = values
    return Sensed(a, w, i, v, ib, temp, tq, bool(flags & SensedFlag.POWERED), mean)


def command_frame(axis: int, channel: str | None = SEGMENT) -> can.Message:
    """A command frame to repack in place each period (:func:`pack_command`)."""
    check_axis(axis)
    return can.Message(arbitration_id=COMMAND_ID_BASE + axis, is_extended_id=False,
                       data=bytearray(COMMAND_LAYOUT.size), channel=channel)


def pack_command(msg: can.Message, count: int, flags: int, resolver: int) -> None:
    COMMAND_LAYOUT.pack_into(msg.data, 0, count, flags, resolver)


def parse_command(msg: can.Message, axis: int) -> tuple[int, CommandFlag, int] | None:
    """(count, flags, resolver word) of axis ``axis``'s command frame, None for anything else."""
    if msg.arbitration_id != COMMAND_ID_BASE + axis or msg.is_extended_id or len(msg.data) != COMMAND_LAYOUT.size:
        return None
    count, flags, resolver = COMMAND_LAYOUT.unpack(msg.data)
    return count, CommandFlag(flags & 0x07), resolver
