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

import struct
from enum import IntFlag
from typing import NamedTuple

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


# the hot paths test and set flags as plain ints: an IntFlag operation costs microseconds at 8 kHz
_POWERED = SensedFlag.POWERED.value
_COMMAND_FLAGS = int(CommandFlag.REVERSE | CommandFlag.REGEN | CommandFlag.SHUNT)
_unpack_sensed = SENSED_LAYOUT.unpack
_pack_sensed = SENSED_LAYOUT.pack_into
_unpack_command = COMMAND_LAYOUT.unpack
_new_tuple = tuple.__new__


class Sensed(NamedTuple):
    """A named tuple (built at 8 kHz: a tuple costs a fraction of a frozen dataclass)."""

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
    pack_sensed_values(msg, s.angle, s.velocity, s.current, s.bus_voltage, s.bus_current, s.temperature, s.torque,
                       s.powered, s.mean_current)


def pack_sensed_values(msg: can.Message, angle: float, velocity: float, current: float, bus_voltage: float,
                       bus_current: float, temperature: float, torque: float, powered: bool,
                       mean_current: float) -> None:
    """:func:`pack_sensed` without building a :class:`Sensed` (the amplifier's 8 kHz path)."""
    _pack_sensed(msg.data, 0, angle, velocity, current, bus_voltage, bus_current, temperature, torque, mean_current,
                 _POWERED if powered else 0)


def parse_sensed(msg: can.Message, axis: int) -> Sensed | None:
    """The sensed values of axis ``axis``'s frame, None for anything else (a non-finite value too)."""
    data = msg.data
    if msg.arbitration_id != SENSED_ID_BASE + axis or msg.is_extended_id or len(data) != SENSED_LAYOUT.size:
        return None
    a, w, i, v, ib, temp, tq, mean, flags = _unpack_sensed(data)
    # a bad frame: no reading of a real sensor is NaN or infinite. 0 * x is (+-)0 for every finite x and NaN
    # for an infinite or NaN one, so one comparison tests all eight (no isfinite call each, 8 kHz)
    if 0.0 * a + 0.0 * w + 0.0 * i + 0.0 * v + 0.0 * ib + 0.0 * temp + 0.0 * tq + 0.0 * mean != 0.0:
        return None
    return _new_tuple(Sensed, (a, w, i, v, ib, temp, tq, flags & _POWERED != 0, mean))  # Sensed(...) minus a frame


def command_frame(axis: int, channel: str | None = SEGMENT) -> can.Message:
    """A command frame to repack in place each period (:func:`pack_command`)."""
    check_axis(axis)
    return can.Message(arbitration_id=COMMAND_ID_BASE + axis, is_extended_id=False,
                       data=bytearray(COMMAND_LAYOUT.size), channel=channel)


def pack_command(msg: can.Message, count: int, flags: int, resolver: int) -> None:
    COMMAND_LAYOUT.pack_into(msg.data, 0, count, flags, resolver)


def parse_command(msg: can.Message, axis: int) -> tuple[int, CommandFlag, int] | None:
    """(count, flags, resolver word) of axis ``axis``'s command frame, None for anything else."""
    cmd = parse_command_raw(msg, axis)
    return None if cmd is None else (cmd[0], CommandFlag(cmd[1]), cmd[2])


def parse_command_raw(msg: can.Message, axis: int) -> tuple[int, int, int] | None:
    """:func:`parse_command` with the flags as a plain int (the :class:`CommandFlag` bits; the amplifier's
    8 kHz path)."""
    data = msg.data
    if msg.arbitration_id != COMMAND_ID_BASE + axis or msg.is_extended_id or len(data) != COMMAND_LAYOUT.size:
        return None
    count, flags, resolver = _unpack_command(data)
    return count, flags & _COMMAND_FLAGS, resolver
