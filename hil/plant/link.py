"""The mechanical link between the servo drives and the plant: the motor shaft, as frames.

It is not CANopen traffic: on the emulated bus it travels on its own segment (``NAME/mech``) of the
same bus server, so it shares the bus clock and is deterministic in lock-step mode; a drive on a
real adapter reaches the plant on a separate ``hil`` bus. All values are on the motor side of the
gear: the plant owns the gear ratios.

Per period T, at each boundary k*T: the plant sends every axis's shaft state x_k; the drive, on
SYNC, reads the latest shaft state and sends its motor torque; the plant holds the last torque of
each axis over [k*T, (k+1)*T] (zero-order hold) and integrates to x_{k+1} at the next boundary.

A drive whose power stage is off (servo off, fault) sends a brake frame instead of a torque frame:
its amplifier shorts the motor phases, which brakes the motor (seed 002 §3.5); the plant holds
the axis until torque frames come again.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import can

SEGMENT = "mech"

TORQUE_ID_BASE = 0x100  # drive of axis N -> plant: motor torque, ID 0x100 + N
SHAFT_ID_BASE = 0x180  # plant -> drive of axis N: shaft state, ID 0x180 + N
BRAKE_ID_BASE = 0x200  # drive of axis N -> plant: amplifier off, motor phases shorted, ID 0x200 + N
MAX_AXES = 0x7F

TORQUE_LAYOUT = struct.Struct("<d")  # motor torque [N*m]
#: N*m, motor side: a torque frame beyond this is refused as a bad value (no servo motor comes near;
#: it keeps a garbage frame from driving the state to infinity).
MAX_MOTOR_TORQUE = 1.0e4
SHAFT_LAYOUT = struct.Struct("<dd")  # motor angle [rad], motor velocity [rad/s]
BRAKE_LAYOUT = struct.Struct("<")  # no data: the identifier says it all


@dataclass(frozen=True, slots=True)
class ShaftState:
    axis: int
    angle: float  # rad, motor side
    velocity: float  # rad/s, motor side


def check_axis(axis: int) -> None:
    if not 1 <= axis <= MAX_AXES:
        raise ValueError(f"axis must be 1..{MAX_AXES}, got {axis}")


def torque_frame(axis: int, torque: float, channel: str | None = SEGMENT) -> can.Message:
    check_axis(axis)
    return can.Message(
        arbitration_id=TORQUE_ID_BASE + axis,
        is_extended_id=False,
        data=TORQUE_LAYOUT.pack(torque),
        channel=channel,
    )


def brake_frame(axis: int, channel: str | None = SEGMENT) -> can.Message:
    check_axis(axis)
    return can.Message(arbitration_id=BRAKE_ID_BASE + axis, is_extended_id=False, data=b"", channel=channel)


def shaft_frame(state: ShaftState, channel: str | None = SEGMENT) -> can.Message:
    check_axis(state.axis)
    return can.Message(
        arbitration_id=SHAFT_ID_BASE + state.axis,
        is_extended_id=False,
        is_fd=True,
        data=SHAFT_LAYOUT.pack(state.angle, state.velocity),
        channel=channel,
    )


def parse_torque(msg: can.Message) -> tuple[int, float] | None:
    """(axis, torque) of a torque frame, None for anything else (wrong ID or length)."""
    axis = msg.arbitration_id - TORQUE_ID_BASE
    if msg.is_extended_id or not 1 <= axis <= MAX_AXES or len(msg.data) != TORQUE_LAYOUT.size:
        return None
    (torque,) = TORQUE_LAYOUT.unpack(msg.data)
    return axis, torque


def parse_shaft(msg: can.Message) -> ShaftState | None:
    """The shaft state of a shaft frame, None for anything else (wrong ID or length)."""
    axis = msg.arbitration_id - SHAFT_ID_BASE
    if msg.is_extended_id or not 1 <= axis <= MAX_AXES or len(msg.data) != SHAFT_LAYOUT.size:
        return None
    angle, velocity = SHAFT_LAYOUT.unpack(msg.data)
    return ShaftState(axis, angle, velocity)


def parse_brake(msg: can.Message) -> int | None:
    """The axis of a brake frame, None for anything else (wrong ID or length)."""
    axis = msg.arbitration_id - BRAKE_ID_BASE
    if msg.is_extended_id or not 1 <= axis <= MAX_AXES or len(msg.data) != BRAKE_LAYOUT.size:
        return None
    return axis
