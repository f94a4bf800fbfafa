"""The plant as a node on the mechanical link (:mod:`hil.plant.link`): torques in, shaft states out.

Per period T, on the bus clock: at boundary k*T the plant sends the shaft state x_k of every
driven axis (motor side); torque frames that arrive during [k*T, (k+1)*T) replace the held torque
of their axis; at (k+1)*T the plant integrates x_k -> x_{k+1} with the torques held then and sends
x_{k+1}. A boundary missed because the process was late (an overrun) is integrated too, so the
plant's time stays on the bus clock. Frames that are not valid torque or brake frames are counted
and ignored; nothing a peer sends can stop the loop.

The amplifier's brake (seed 002 §3.5: with its power off an amplifier shorts the motor phases, which
keeps the arm from falling under gravity): an axis is braked (no torque, held where it is, by
:meth:`Plant.set_brake`) while its drive sends brake frames (servo off, fault) and when its drive
goes silent for :data:`DRIVE_LOST_AFTER` (the drive died); its next torque frame releases it.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import can

from hil.bus.timebase import Periodic, Timebase, timebase_for
from hil.errors import ConfigError
from hil.loopstats import LoopStats
from hil.plant.compiled import CompiledPlantLoop
from hil.plant.integrator import Plant
from hil.plant.link import (
    MAX_AXES,
    MAX_MOTOR_TORQUE,
    SEGMENT,
    SHAFT_LAYOUT,
    TORQUE_ID_BASE,
    TORQUE_LAYOUT,
    ShaftState,
    parse_brake,
    parse_torque,
    shaft_frame,
)

log = logging.getLogger("hil.plant")

#: s of bus time without a torque frame from a drive that sent one: its amplifier is off. Far above a
#: paced system's longest stall seen (RT throttling, ~75 ms), far below a restart (seconds).
DRIVE_LOST_AFTER = 0.2
TORQUE_UNPACK = TORQUE_LAYOUT.unpack
SHAFT_PACK_INTO = SHAFT_LAYOUT.pack_into


@dataclass
class PlantStats:
    """Counters of one plant process (all frames received are in exactly one of the frame counters)."""

    periods: int = 0  # boundaries integrated to (overruns included)
    overruns: int = 0  # boundaries that passed while the plant was still busy
    torque_frames: int = 0  # valid torque frames applied
    brake_frames: int = 0  # valid brake frames (the drive's amplifier is off) applied
    ignored_frames: int = 0  # not a torque or brake frame: other ID, extended, remote, error frame, wrong length
    unknown_axis: int = 0  # a well-formed torque or brake frame for an axis this plant does not drive
    bad_values: int = 0  # a torque frame carrying NaN, infinity or more than MAX_MOTOR_TORQUE
    drive_losses: int = 0  # times a driven axis's torque frames stopped and its brake engaged
    compute_s: float = 0.0  # total time spent integrating and sending
    compute_max_s: float = 0.0

    def summary(self) -> str:
        return " ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in asdict(self).items())


class PlantProcess:
    """Run a :class:`Plant` on a bus: ``step()`` one period at a time, or ``run()`` until stopped.

    ``axes`` are the link's axis numbers of the plant's driven joints, in joint order (default:
    joint index + 1, so the drive of axis N drives joint N).
    """

    def __init__(
        self,
        bus: can.BusABC,
        plant: Plant,
        period: float = 1e-3,
        *,
        axes: Sequence[int] | None = None,
        timebase: Timebase | None = None,
        channel: str | None = SEGMENT,
    ) -> None:
        if not (period > 0.0 and math.isfinite(period)):
            raise ConfigError(f"period must be positive, got {period}")
        self.bus = bus
        self.plant = plant
        self.period = period
        self.channel = channel
        joints = plant.active
        numbers = [j + 1 for j in joints] if axes is None else list(axes)
        if len(numbers) != len(joints) or len(set(numbers)) != len(numbers):
            raise ConfigError(f"need {len(joints)} distinct axis numbers for joints {joints}, got {numbers}")
        if any(not 1 <= a <= MAX_AXES for a in numbers):
            raise ConfigError(f"axis numbers must be 1..{MAX_AXES}, got {numbers}")
        self.axis_of_joint = dict(zip(joints, numbers, strict=True))
        self.joint_of_axis = {a: j for j, a in self.axis_of_joint.items()}
        self._joint_of_torque_id = {TORQUE_ID_BASE + a: j for a, j in self.joint_of_axis.items()}
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self.stats = PlantStats()
        self._periodic: Periodic | None = None
        self._frames: list[can.Message] | None = None
        self._packing: list[tuple[bytearray, int, float]] = []  # per shaft frame: its data, joint, 1 / ratio
        self._joint_scale = [(j, 1.0 / plant.ratio[j]) for j in self.axis_of_joint]
        self._heard: dict[int, int] = {}  # joint -> period index of its drive's last frame
        self._lost: set[int] = set()  # joints whose drive went silent
        self._braked: set[int] = set()  # joints this process braked (a silent drive, an amplifier off)
        self._lost_after = max(1, round(DRIVE_LOST_AFTER / period))
        self._check_after = -1  # _check_drives is due past this period index (see there)
        self.fast: CompiledPlantLoop | None = None  # run()'s compiled loop, where it has one

    # -- frames ---------------------------------------------------------------------------------
    def handle_frame(self, msg: can.Message) -> None:
        """Apply one received frame: a torque frame sets its axis's held torque (and releases its brake), a
        brake frame brakes its axis; anything else is counted."""
        joint = self._joint_of_torque_id.get(msg.arbitration_id)
        if joint is not None and not (msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame):
            # the frame of every driven axis every period: what parse_torque would accept, parsed here (a
            # wrong length fails to unpack and takes the counting path below)
            try:
                (torque,) = TORQUE_UNPACK(msg.data)
            except struct.error:
                pass
            else:
                self._apply_torque(joint, torque)
                return
        if msg.is_error_frame or msg.is_remote_frame:
            self.stats.ignored_frames += 1
            return
        parsed = parse_torque(msg)
        if parsed is None:
            self._brake_frame(msg)
            return
        axis, torque = parsed
        joint = self.joint_of_axis.get(axis)
        if joint is None:
            self.stats.unknown_axis += 1
            return
        self._apply_torque(joint, torque)

    def _apply_torque(self, joint: int, torque: float) -> None:
        if not abs(torque) <= MAX_MOTOR_TORQUE:  # also catches NaN
            self.stats.bad_values += 1
            log.warning("axis %d: ignored a torque of %r N*m (limit %g)", self.axis_of_joint[joint], torque,
                        MAX_MOTOR_TORQUE)
            return
        self.plant.tau_motor[joint] = torque  # set_motor_torque() without its float(): unpacked as a float
        self.stats.torque_frames += 1
        periodic = self._periodic
        self._heard[joint] = periodic.index if periodic is not None else 0
        if joint in self._braked:
            self._braked.discard(joint)
            self.plant.set_brake(joint, False)
            if joint in self._lost:
                self._lost.discard(joint)
                log.warning("axis %d: torque frames again: brake released", self.axis_of_joint[joint])

    def _brake_frame(self, msg: can.Message) -> None:
        """The drive's amplifier is off, its motor phases shorted: no torque, the axis held (seed 002 §3.5)."""
        axis = parse_brake(msg)
        if axis is None:
            self.stats.ignored_frames += 1
            return
        joint = self.joint_of_axis.get(axis)
        if joint is None:
            self.stats.unknown_axis += 1
            return
        self.stats.brake_frames += 1
        self._heard[joint] = self._periodic.index if self._periodic is not None else 0
        if joint in self._lost:
            self._lost.discard(joint)
            log.warning("axis %d: its drive is back with the amplifier off: brake held", axis)
        self._engage(joint)

    def _engage(self, joint: int) -> None:
        if joint not in self._braked:
            self._braked.add(joint)
            self.plant.set_motor_torque(joint, 0.0)
            self.plant.set_brake(joint, True)

    def _check_drives(self, index: int) -> None:
        """An axis whose drive sent frames and then went silent for DRIVE_LOST_AFTER: its amplifier is
        off, its phases shorted (seed 002 §3.5): no torque, the brake holds it until frames come back."""
        limit = self._lost_after
        for joint, heard in self._heard.items():
            if joint not in self._lost and index - heard > limit:
                self._lost.add(joint)
                self._engage(joint)
                self.stats.drive_losses += 1
                log.warning("axis %d: no frame from its drive for %d periods: the drive is gone, brake engaged",
                            self.axis_of_joint[joint], index - heard)
        # A frame only moves a drive's period index forward, so none of the live drives can be silent for
        # more than the limit before the one heard longest ago is: no check is due until then (a drive
        # heard later, or back, is heard at or after that one). With none live, the next period checks.
        live = [heard for joint, heard in self._heard.items() if joint not in self._lost]
        self._check_after = min(live) + limit if live else index

    def shaft_states(self) -> list[ShaftState]:
        p = self.plant
        return [ShaftState(axis, p.motor_angle(j), p.motor_velocity(j)) for j, axis in self.axis_of_joint.items()]

    def shaft_frames(self) -> list[can.Message]:
        """The shaft frames of the current state, one per driven axis (hil.plant.link's format).

        The frames are built once and their data repacked in place each period: every bus sends
        (serialises or copies) a frame before ``send`` returns, so reusing it is safe.
        """
        frames = self._frames
        if frames is None:
            frames = self._frames = [shaft_frame(s, channel=self.channel) for s in self.shaft_states()]
            self._packing = [(msg.data, joint, inv) for msg, (joint, inv) in zip(frames, self._joint_scale,
                                                                                    strict=True)]
        q, v = self.plant.q, self.plant.v
        for data, joint, inv in self._packing:
            SHAFT_PACK_INTO(data, 0, q[joint] * inv, v[joint] * inv)
        return frames

    def publish(self) -> None:
        send = self.bus.send
        for msg in self.shaft_frames():
            send(msg)

    # -- the period loop ------------------------------------------------------------------------
    def start(self) -> None:
        """Start the period grid at the bus clock's now and send x_0."""
        self._periodic = Periodic(self.timebase, self.period, on_frame=self.handle_frame)
        set_wake = getattr(self.bus, "set_wake_filters", None)  # the hil bus: see docs/architecture.md
        if set_wake is not None:
            set_wake([])  # torque frames are held until the next boundary: none needs to wake the plant
        self.publish()

    def step(self, on_sample: Callable[[float, float], None] | None = None) -> int:
        """Wait for the next boundary (applying frames as they come), integrate to it, send the state.

        ``on_sample(t, s)`` once the state of boundary ``t`` is sent, ``s`` the seconds from the wake-up
        to then (hil.loopstats.LoopStats.record)."""
        if self._periodic is None:
            self.start()
        periodic = self._periodic
        assert periodic is not None
        before = periodic.index
        missed = periodic.missed
        index = periodic.wait()
        return self._finish(index, before, periodic.missed - missed, time.perf_counter(), on_sample)

    def _finish(self, index: int, before: int, missed: int, t0: float,
                on_sample: Callable[[float, float], None] | None) -> int:
        """The period after its wait (``t0``: when it ended; ``missed``: the boundaries it skipped): the drives'
        silence check, the integration, the shaft frames, the figures (also where the compiled loop hands a
        period over: hil/plant/compiled.py)."""
        periodic = self._periodic
        assert periodic is not None
        if index > self._check_after and self._heard:
            self._check_drives(index)
        self.plant.advance((index - before) * self.period)
        self.publish()
        spent = time.perf_counter() - t0
        if on_sample is not None:
            on_sample(periodic.deadline(index), spent)
        stats = self.stats
        stats.periods += index - before
        stats.overruns += missed
        stats.compute_s += spent
        if spent > stats.compute_max_s:
            stats.compute_max_s = spent
        return index

    def run(self, until: threading.Event | float | None = None, periods: int | None = None,
            on_sample: Callable[[float, float], None] | None = None, *, compiled: bool = True,
            loop: LoopStats | None = None) -> PlantStats:
        """Step until ``until`` is set (an Event) or reached (a bus-clock time), or for ``periods``;
        ``on_sample`` as in :meth:`step`, ``loop``: the periods' figures (its ``record`` is then
        ``on_sample``). ``compiled``: the periods in hil/plant/_loop.c where it can run
        (:class:`~hil.plant.compiled.CompiledPlantLoop`: the same frames and state, bit for bit; not with an
        Event or a count of ``periods``)."""
        if loop is not None:
            on_sample = loop.record
        if self._periodic is None:
            self.start()
        stop = until if isinstance(until, threading.Event) else None  # the kind of ``until`` decided once
        end = until if isinstance(until, float | int) else None
        now = self.timebase.now
        done = 0
        self.fast = fast = CompiledPlantLoop.build(self) if compiled and stop is None and periods is None else None
        while (stop is None or not stop.is_set()) and (end is None or now() < end) and (
                periods is None or done < periods):
            if fast is not None and fast.run(end, on_sample, loop):
                continue
            self.step(on_sample)
            done += 1
        return self.stats
