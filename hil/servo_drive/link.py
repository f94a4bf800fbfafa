"""The drive's end of the mechanical link: where the motor torque goes and the shaft state comes from.

One small interface, :class:`ShaftLink`, with three implementations:

* :class:`SegmentLink`: the link frames of :mod:`hil.plant.link` on the drive's own bus object,
  told apart by ``msg.channel == "mech"`` (the emulated bus routes by ``Message.channel``). The
  drive hands each received frame of :attr:`ShaftLink.segment` to :meth:`ShaftLink.accept` before it
  handles the CANopen frames of the same wake (:meth:`ShaftLink.offer` is the same test as one call).
* :class:`BusLink`: the same frames on a separate bus object (a drive on a real adapter reaching
  the plant over a ``hil`` bus, or a second ``virtual`` channel in tests); drained without blocking.
* :class:`InertiaLoad`: no plant; a rigid inertia with viscous friction integrated exactly over
  each period with the torque held (zero-order hold), for unit tests and a drive on its own.

Once per SYNC the drive sends either its motor torque (:meth:`ShaftLink.send_torque`, the power stage
on) or the amplifier's brake (:meth:`ShaftLink.send_brake`, the power stage off: the motor phases
shorted, seed 002 §3.5). The per-SYNC path allocates nothing it can reuse: the shaft state is kept as
an (angle, velocity) tuple (:meth:`ShaftLink.latest_values`), the torque and brake frames are built
once and the torque repacked into the same frame each time.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod

import can

from hil.plant.link import (
    SEGMENT,
    SHAFT_ID_BASE,
    SHAFT_LAYOUT,
    TORQUE_LAYOUT,
    ShaftState,
    brake_frame,
    check_axis,
    torque_frame,
)


class ShaftLink(ABC):
    """What the drive needs of the mechanics, once per SYNC."""

    #: the channel (segment) of the link's frames on the drive's own bus, None when none come there:
    #: the drive takes a frame of it with :meth:`accept` (what :meth:`offer` does, without the call)
    segment: str | None = None

    def __init__(self, axis: int) -> None:
        check_axis(axis)
        self.axis = axis
        self._shaft_id = SHAFT_ID_BASE + axis
        self._latest: tuple[float, float] | None = None  # (angle rad, velocity rad/s), motor side
        self.frames = 0
        self._frames_seen = 0
        self.quiet = 0  # latest() calls (SYNCs) since the last new shaft state, once one came
        self.foreign = 0  # link frames for other axes or malformed
        self.send_failures = 0
        self._drains = type(self)._drain is not ShaftLink._drain  # a link that pulls frames (else no call per SYNC)

    def offer(self, msg: can.Message) -> bool:
        """True when ``msg`` is a link frame (consumed here); CANopen frames return False."""
        return False

    def accepted_ids(self) -> tuple[int, ...]:
        """COB-IDs the link needs from the drive's own bus (for its acceptance filter)."""
        return ()

    def latest_values(self) -> tuple[float, float] | None:
        """(angle, velocity) of the newest shaft state received, None before the first (called once per
        SYNC: it counts the SYNCs without a new state, :attr:`quiet`)."""
        if self._drains:
            self._drain()
        if self.frames != self._frames_seen:
            self._frames_seen = self.frames
            self.quiet = 0
        elif self.frames:
            self.quiet += 1
        return self._latest

    def latest(self) -> ShaftState | None:
        """:meth:`latest_values` as a :class:`ShaftState`."""
        values = self.latest_values()
        return None if values is None else ShaftState(self.axis, *values)

    def lost(self, syncs: int) -> bool:
        """True once no new shaft state came for ``syncs`` SYNCs after there was one: the plant is gone."""
        return self.quiet >= syncs

    def send_torque(self, torque: float, period: float) -> None:
        """The motor torque [N*m] for the coming period."""
        try:
            self._send_torque(torque, period)
        except can.CanError:
            self.send_failures += 1

    def send_brake(self, period: float) -> None:
        """The power stage is off for the coming period: the amplifier shorts the motor phases (a brake)."""
        try:
            self._send_brake(period)
        except can.CanError:
            self.send_failures += 1

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release what the link opened (idempotent)."""

    def accept(self, msg: can.Message) -> None:
        """A shaft frame of this axis (hil.plant.link's format) is the new state; anything else is foreign."""
        data = msg.data
        if msg.arbitration_id != self._shaft_id or msg.is_extended_id or len(data) != SHAFT_LAYOUT.size:
            self.foreign += 1
            return
        self.frames += 1
        self._latest = SHAFT_LAYOUT.unpack(data)

    def _drain(self) -> None:  # noqa: B027 - optional hook
        """Pull pending frames (links that own a bus)."""

    @abstractmethod
    def _send_torque(self, torque: float, period: float) -> None: ...

    def _send_brake(self, period: float) -> None:
        """A link without a brake message: no torque."""
        self._send_torque(0.0, period)


class SegmentLink(ShaftLink):
    """Link frames on the drive's bus, on the ``mech`` segment of the emulated bus."""

    def __init__(self, bus: can.BusABC, axis: int, channel: str = SEGMENT) -> None:
        super().__init__(axis)
        self.bus = bus
        self.channel = channel
        self.segment = channel
        self._torque = torque_frame(axis, 0.0, channel=channel)
        self._brake = brake_frame(axis, channel=channel)

    def accepted_ids(self) -> tuple[int, ...]:
        return (self._shaft_id,)

    def offer(self, msg: can.Message) -> bool:
        if msg.channel != self.channel:
            return False
        self.accept(msg)
        return True

    def send_torque(self, torque: float, period: float) -> None:
        # ShaftLink.send_torque with _send_torque inline: once per SYNC (and per mech period of an amplifier)
        frame = self._torque
        TORQUE_LAYOUT.pack_into(frame.data, 0, torque)
        try:
            self.bus.send(frame)
        except can.CanError:
            self.send_failures += 1

    def _send_torque(self, torque: float, period: float) -> None:
        frame = self._torque
        TORQUE_LAYOUT.pack_into(frame.data, 0, torque)
        self.bus.send(frame)

    def _send_brake(self, period: float) -> None:
        self.bus.send(self._brake)


class BusLink(ShaftLink):
    """Link frames on a separate bus object (every frame on it is a link frame)."""

    def __init__(self, bus: can.BusABC, axis: int, owns_bus: bool = False) -> None:
        super().__init__(axis)
        self.bus = bus
        self.owns_bus = owns_bus
        self._torque = torque_frame(axis, 0.0, channel=None)
        self._brake = brake_frame(axis, channel=None)

    def _drain(self) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.accept(msg)

    def _send_torque(self, torque: float, period: float) -> None:
        frame = self._torque
        TORQUE_LAYOUT.pack_into(frame.data, 0, torque)
        self.bus.send(frame)

    def _send_brake(self, period: float) -> None:
        self.bus.send(self._brake)

    def close(self) -> None:
        if self.owns_bus:
            self.bus.shutdown()


class InertiaLoad(ShaftLink):
    """A rigid inertia J with viscous friction b: J*w' = T - b*w, exact over each held-torque period; the
    amplifier's brake stops it where it is (as the plant's brake does)."""

    def __init__(self, axis: int, inertia: float, damping: float = 0.0) -> None:
        super().__init__(axis)
        if inertia <= 0:
            raise ValueError(f"inertia must be positive, got {inertia}")
        self.inertia = inertia
        self.damping = damping
        self.angle = 0.0
        self.velocity = 0.0
        self._latest = (0.0, 0.0)

    def _send_torque(self, torque: float, period: float) -> None:
        j, b, w0 = self.inertia, self.damping, self.velocity
        if b > 0:
            tau = j / b
            w_inf = torque / b
            decay = math.exp(-period / tau)
            self.velocity = w_inf + (w0 - w_inf) * decay
            self.angle += w_inf * period + (w0 - w_inf) * tau * (1 - decay)
        else:
            accel = torque / j
            self.velocity = w0 + accel * period
            self.angle += w0 * period + 0.5 * accel * period * period
        self._latest = (self.angle, self.velocity)

    def _send_brake(self, period: float) -> None:
        self.velocity = 0.0
        self._latest = (self.angle, 0.0)
