"""One UNIQ axis's PWM amplifier and motor as a process (``hil amp``): the card on one side, the plant on
the other (docs/uniq.md, "The system as processes").

**Its two links.** To the card, the ``NAME/amp`` segment (:mod:`hil.uniq.link`): every card period
``T`` = 125 µs at ``t_j`` it sends what its sensors read and takes the card's command. To the plant,
the ``NAME/mech`` segment, exactly as a servo drive reaches it (:class:`hil.servo_drive.link.SegmentLink`,
the frames of :mod:`hil.plant.link`): the plant sends the motor shaft state at its 1 ms boundaries
``k P`` and integrates ``[k P, (k+1) P]`` with the last torque frame it got before ``(k+1) P``.

**A card period** ``[t_j, t_{j+1}]``:

1. at ``t_j`` (an instant of the bus clock) send the sensed frame of ``t_j`` (the shaft state
   extrapolated from the plant's last one);
2. the card's command comes at ``t_j + 2q`` (the plant's shaft frame of a boundary at ``t_j + q``
   becomes the extrapolation's base); neither wakes the amplifier: at its next wake, ``t_{j+1}``,
   it latches the command (:meth:`PwmAmplifier.command`: it reloads at the first PWM period start
   after ``t_j``, as it would have at ``t_j + 2q``) and advances the model over ``[t_j, t_{j+1}]``
   with the rotor at ``angle + velocity (t - t_shaft)``: one wake per card period;
3. except in the last card period of a plant period: there it wakes once more at ``t_j + T/2``
   (the command is in by then), advances, and sends the mean motor torque of the plant period
   (before the plant integrates at ``(k+1) P``).

Either way the model sees the same commands at the same instants as if it woke for each (the same
sensed frames and commands, bit for bit, as a first version that did); no frame wakes it (its wake
filters are empty): 1 + 1/8 wake-ups per card period instead of 2, and a wake-up is the largest cost of
a process per card period (bench/uniq.py).

So the plant integrates each millisecond with the torque the amplifier's exact switching model
produced over the same millisecond: the plant stays at 1 ms (its RK4 would cost 8 times as much at
125 µs) while the electrical side runs at the PWM's own resolution (docs/uniq.md gives the error of
the linear extrapolation: far below a resolver count).

**No command** for :data:`WATCHDOG_PERIODS` card periods (the card died or hangs): the amplifier
switches its power off, which shorts the phases (seed 002 §3.5): the back-EMF drives a braking
current and the torque frames carry that braking torque (a dynamic brake, velocity-proportional),
while the bus bleeds down so the card would see it. The next command switches it on again.

Bad frames are counted, never raised; nothing the card or the plant sends stops the loop.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from time import perf_counter
from typing import Any

import can

from hil import compiled, futex
from hil.amplifier import CARD_SAMPLE_PERIOD, PWM_COUNTS, AmplifierError, PwmAmplifier
from hil.amplifier.amplifier import _EPS
from hil.bus import wire
from hil.bus.shm import NEVER
from hil.bus.timebase import Timebase, timebase_for
from hil.errors import ConfigError
from hil.loopstats import LoopStats, record_rows
from hil.plant.link import SEGMENT as MECH_SEGMENT
from hil.plant.link import SHAFT_ID_BASE, SHAFT_LAYOUT, TORQUE_LAYOUT
from hil.servo_drive.link import SegmentLink
from hil.uniq.link import (
    COMMAND_ID_BASE,
    COMMAND_LAYOUT,
    SEGMENT,
    SENSED_LAYOUT,
    CommandFlag,
    SensedFlag,
    check_axis,
    pack_sensed_values,
    parse_command_raw,
    sensed_frame,
)
from hil.uniq.params import RESOLVER_LSB, AxisParams

log = logging.getLogger("hil.amp")
#: hil/uniq/_fast.c: AmpProcess.run's loop compiled (None: not built, or HIL_PURE_PYTHON)
_fast = compiled.load("hil.uniq._fast")

#: card periods without a command after which the amplifier switches its power off (phases shorted):
#: 8 periods = 1 ms, the plant's period: a card that misses a whole millisecond is gone
WATCHDOG_PERIODS = 8
STD_MASK = 0x7FF
BAD_FRAMES_LOGGED = 3  # the first bad frames of a process are logged, the rest only counted
MAX_SHAFT_VELOCITY = 1e4  # rad/s at the motor: a shaft frame beyond this (or NaN) is refused as a bad value
# the command's flags tested as plain ints (an IntFlag operation costs microseconds at 8 kHz)
_REVERSE, _REGEN, _SHUNT = CommandFlag.REVERSE.value, CommandFlag.REGEN.value, CommandFlag.SHUNT.value


@dataclass
class AmpStats:
    periods: int = 0  # card periods advanced
    commands: int = 0  # valid commands applied
    missed_commands: int = 0  # card periods without a command (by mid-period in a plant period's last one)
    bad_frames: int = 0  # frames on its links that are neither its command nor its shaft state
    shaft_frames: int = 0
    torque_frames: int = 0
    power_offs: int = 0  # times the watchdog switched the power off
    compiled: int = 0  # card periods in the compiled loop (hil/uniq/_fast.c)

    def summary(self) -> str:
        return " ".join(f"{k}={v}" for k, v in asdict(self).items())


def grid_ns(seconds: float) -> int:
    return round(seconds * 1e9)


def check_periods(period: float, mech_period: float, watchdog: int = WATCHDOG_PERIODS) -> None:
    """The card period must divide the plant's (ConfigError otherwise), the watchdog be >= 1 period."""
    if not (math.isfinite(period) and math.isfinite(mech_period) and period > 0 and mech_period > 0):
        raise ConfigError(f"periods must be positive, got {period!r} and {mech_period!r}")
    card_ns, mech_ns = grid_ns(period), grid_ns(mech_period)
    if card_ns <= 0 or mech_ns < card_ns or mech_ns % card_ns:
        raise ConfigError(f"the plant period {mech_period:g} s must be a whole number of card periods {period:g} s")
    if watchdog < 1:
        raise ConfigError(f"watchdog must be >= 1 card period, got {watchdog}")


class AmpProcess:
    """Run a :class:`PwmAmplifier` between the card (``amp`` segment) and the plant (``mech`` segment) of
    ``bus``, a timed hil client joined to both (``Message.channel`` tells them apart)."""

    def __init__(self, bus: can.BusABC, axis: int, params: AxisParams, *, period: float = CARD_SAMPLE_PERIOD,
                 mech_period: float = 1e-3, watchdog: int = WATCHDOG_PERIODS,
                 timebase: Timebase | None = None) -> None:
        check_axis(axis)
        check_periods(period, mech_period, watchdog)
        self.period_ns = grid_ns(period)
        self.mech_period_ns = grid_ns(mech_period)
        self.bus = bus
        self.axis = axis
        self.period = self.period_ns / 1e9
        self.per_mech = self.mech_period_ns // self.period_ns
        self.watchdog = watchdog
        self.amp = PwmAmplifier(params.motor, params.bus)
        self.link = SegmentLink(bus, axis, MECH_SEGMENT)
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self.stats = AmpStats()
        self._sensed = sensed_frame(axis)
        self._shaft_frames = 0
        self._base = (0.0, 0.0, 0.0)  # (angle rad, velocity rad/s, at s): the shaft state extrapolated
        self._has_base = False  # a usable shaft state came
        self._origin_ns: int | None = None
        self.index = 0  # card periods since the origin
        self._quiet = 0  # card periods since the last command
        self._command: tuple[int, int, int] | None = None  # count, CommandFlag bits, resolver word
        self._pending: float | None = None  # start of the card period whose command is still to apply
        self._torque_sum = 0.0
        self._last_torque = 0.0
        # set by stop() from any thread (a bool store is atomic): read every period without the
        # threading.Event.is_set frame
        self._stopped = False

    def stop(self) -> None:
        self._stopped = True

    # -- frames -------------------------------------------------------------------------------------
    def _handle(self, msg: can.Message) -> bool:
        """Take one frame; True when it is a command (of the period under way)."""
        if msg.channel == SEGMENT:
            cmd = parse_command_raw(msg, self.axis)
            if cmd is None:
                self._bad(msg)
                return False
            self._command = cmd
            return True
        if self.link.offer(msg) and self.link.frames != self._shaft_frames:
            self._shaft_frames = self.link.frames
            self.stats.shaft_frames += 1
            values = self.link.latest_values()
            if values is not None and not (math.isfinite(values[0]) and abs(values[1]) <= MAX_SHAFT_VELOCITY):
                self._bad(msg)
            elif values is not None:
                # the state of the plant boundary at or before the frame's stamp
                ts = grid_ns(msg.timestamp)
                origin = self._origin_ns or 0
                boundary = origin + (ts - origin) // self.mech_period_ns * self.mech_period_ns
                self._base = (values[0], values[1], boundary / 1e9)
                self._has_base = True
            return False
        if msg.channel != MECH_SEGMENT:
            self._bad(msg)
        return False

    def _bad(self, msg: can.Message) -> None:
        """Count a frame that is neither this axis's command nor a usable shaft state (the first few logged)."""
        self.stats.bad_frames += 1
        if self.stats.bad_frames <= BAD_FRAMES_LOGGED:
            log.warning("axis %d: ignored a frame on %s: id 0x%X, %d bytes %s", self.axis, msg.channel,
                        msg.arbitration_id, len(msg.data), bytes(msg.data).hex())

    # -- the loop -----------------------------------------------------------------------------------
    def start(self, timeout: float | None = None) -> bool:
        """Wait for the plant's first shaft state (bus time; ``timeout`` s, None: for ever) and start the
        card-period grid at the plant boundary it was sent at. False when none came."""
        tb = self.timebase
        deadline = None if timeout is None else tb.now() + timeout
        set_wake = getattr(self.bus, "set_wake_filters", None)
        while not self._has_base:
            if self._stopped:
                return False
            if deadline is None:
                msg = self.bus.recv(timeout=None)
            else:
                msg = tb.recv_until(deadline)
                if msg is None:
                    return False
            if msg is not None:
                self._handle(msg)
        self._origin_ns = round(self._base[2] * 1e9)
        if set_wake is not None:  # from now on no frame ends a wait: the amplifier wakes at its instants
            set_wake([])
        return True

    def _shaft_at(self, t: float) -> tuple[float, float]:
        """The shaft state extrapolated to ``t`` from the plant's last one."""
        angle, velocity, t0 = self._base
        return angle + velocity * (t - t0), velocity

    def instant(self, index: int) -> float:
        assert self._origin_ns is not None
        return (self._origin_ns + index * self.period_ns) / 1e9

    def step(self, on_sample: Callable[[float, float], None] | None = None) -> None:
        """One card period (module docstring): woken at ``t_j``, finish the period before if it waits (its
        command came meanwhile without waking the amplifier), send the sensed frame of ``t_j``; in the last
        card period of a plant period wait for the command at once and finish it now, so that the plant
        period's torque reaches the plant before its boundary. ``on_sample(t_j, s)``: the period's work
        took ``s`` seconds of wall time from the wake-up (the card's convention, :meth:`UniqCard.step`)."""
        tb = self.timebase
        j = self.index
        t = self.instant(j)
        while (msg := tb.recv_until(t)) is not None:
            self._handle(msg)
        woke = perf_counter()
        if self._pending is not None:
            self._finish(self._pending)
        amp = self.amp
        angle, velocity = self._shaft_at(t)
        pack_sensed_values(self._sensed, angle, velocity, amp.current, amp.bus_voltage, amp.bus_current,
                           amp.temperature, self._last_torque, amp.powered, amp.mean_current)
        try:
            self.bus.send(self._sensed)
        except can.CanError:
            log.debug("sensed frame not sent", exc_info=True)
        self.index = j + 1
        if self.index % self.per_mech == 0:
            self._mech_tail(t, woke, on_sample)
            return
        self._pending = t
        if on_sample is not None:
            on_sample(t, perf_counter() - woke)

    def _mech_tail(self, t: float, woke: float, on_sample: Callable[[float, float], None] | None) -> None:
        """The end of a plant period's last card period ``t`` (woken at ``woke``): its command, then the
        plant period's mean torque to the plant."""
        deadline = t + 0.5 * self.period  # the command (t + 2q) is in by then without waking it
        while (msg := self.timebase.recv_until(deadline)) is not None:
            self._handle(msg)
        self._finish(t)
        self.link.send_torque(self._torque_sum / self.per_mech, self.per_mech * self.period)
        self.stats.torque_frames += 1
        self._torque_sum = 0.0
        if on_sample is not None:
            on_sample(t, perf_counter() - woke)

    def _finish(self, t: float) -> None:
        """Advance the card period that began at ``t`` with the command that came for it (or none)."""
        cmd = self._command
        if cmd is not None:  # the command applied here, not in a method of its own (8 kHz)
            count, flags, resolver = cmd
            self._quiet = 0
            amp = self.amp
            if not amp.powered:
                amp.power(True)
                log.warning("axis %d: commands again: power on", self.axis)
            try:
                amp.command(count, flags & _REVERSE != 0, resolver * RESOLVER_LSB, flags & _REGEN != 0,
                            flags & _SHUNT != 0)
            except AmplifierError:
                self.stats.bad_frames += 1
            else:
                self.stats.commands += 1
            self._command = None
        else:
            self._missed()
        self._pending = None
        angle, velocity = self._shaft_at(t)
        torque = self.amp.advance(self.period, angle, velocity)
        self._last_torque = torque
        self._torque_sum += torque
        self.stats.periods += 1

    def _missed(self) -> None:
        """A card period without a command: count it; the watchdog's last one switches the power off."""
        amp = self.amp
        self.stats.missed_commands += 1
        self._quiet += 1
        if self._quiet == self.watchdog and amp.powered:
            amp.power(False)
            self.stats.power_offs += 1
            log.warning("axis %d: no command for %d card periods: power off, phases shorted", self.axis,
                        self._quiet)

    def run(self, until: float | None = None, on_sample: Callable[[float, float], None] | None = None, *,
            loop: LoopStats | None = None, compiled: bool = True) -> AmpStats:
        """Start (:meth:`start`) and step until :meth:`stop` or the bus clock reaches ``until``; after each
        period ``on_sample(t, s)`` or ``loop``'s record. ``compiled``: in hil/uniq/_fast.c's loop where it
        can run (:class:`CompiledAmpLoop`: the same frames and state, bit for bit)."""
        if loop is not None:
            on_sample = loop.record
        if self._origin_ns is None and not self.start():
            return self.stats
        fast = CompiledAmpLoop.build(self) if compiled else None
        while not self._stopped:
            if until is not None and self.instant(self.index) >= until:
                break
            if fast is not None and fast.run(until, on_sample, loop):
                continue
            self.step(on_sample)
        return self.stats


class CompiledAmpLoop:
    """Runs an :class:`AmpProcess`'s card periods in hil/uniq/_fast.c's ``AmpLoop``, a batch per call.

    As :class:`hil.uniq.card.CompiledCardLoop` does for the card: the process keeps its state, each call
    copies it into the loop and back, and what the loop hands back (a bad frame, two frames due at one
    instant, routes out of date) the Python path takes: the frames it pulled go back to the port's ready
    queue and future heap, a period stopped in its per-mech tail resumes there (:meth:`AmpProcess._mech_tail`)."""

    def __init__(self, process: AmpProcess, port: Any, amp_gseg: int, mech_gseg: int) -> None:
        assert _fast is not None
        self.process = process
        self.port = port
        amp = process.amp
        sensed, torque = process._sensed, process.link._torque
        self._routes = ((amp_gseg, sensed.arbitration_id, False), (mech_gseg, torque.arbitration_id, False))
        self._flags = (wire.frame_flags(sensed), wire.frame_flags(torque))
        self._done, self._tail = (_fast.R_BATCH, _fast.R_UNTIL), _fast.R_TAIL
        assert process._origin_ns is not None
        self.loop = _fast.AmpLoop(
            base=port.shared.base, index=port.index, tid=futex.thread_id(), never=NEVER, extended_flag=wire.EXTENDED,
            amp_gseg=amp_gseg, mech_gseg=mech_gseg, command_id=COMMAND_ID_BASE + process.axis,
            shaft_id=SHAFT_ID_BASE + process.axis, sensed=(sensed.arbitration_id, self._flags[0]),
            torque=(torque.arbitration_id, self._flags[1]),
            periods=(process.period_ns, process.mech_period_ns, process._origin_ns, process.watchdog, process.period,
                     RESOLVER_LSB, MAX_SHAFT_VELOCITY),
            flags=(_REVERSE, _REGEN, _SHUNT, SensedFlag.POWERED.value),
            model=(amp._six, amp._pole_pairs, amp._kph, amp._r, amp._tau, amp._period, float(PWM_COUNTS), _EPS,
                   amp.time),
            bus=amp._settle_constants, error=AmplifierError, late_after=process.period)

    @classmethod
    def build(cls, process: AmpProcess) -> CompiledAmpLoop | None:
        """The compiled loop for ``process``, or None where only the Python path runs."""
        if _fast is None:
            return None
        bus: Any = process.bus
        loop_port = getattr(bus, "loop_port", None)  # a HilBus: a timed client in lock-step, or paced
        port = loop_port() if loop_port is not None else None
        if port is None or process.timebase is not bus:
            return None
        if process.amp.trace is not None or not process.amp.compiled:
            return None
        if not isinstance(process.link, SegmentLink) or process._origin_ns is None:
            return None
        if (SENSED_LAYOUT.format, COMMAND_LAYOUT.format, SHAFT_LAYOUT.format, TORQUE_LAYOUT.format) != (
                _fast.SENSED_FORMAT, _fast.COMMAND_FORMAT, _fast.SHAFT_FORMAT, _fast.TORQUE_FORMAT):
            return None  # a layout the loop was not written for
        names = {name: gseg for gseg, name in port.segment_names.items()}
        if SEGMENT not in names or MECH_SEGMENT not in names:
            return None
        return cls(process, port, names[SEGMENT], names[MECH_SEGMENT])

    def run(self, until: float | None, on_sample: Callable[[float, float], None] | None,
            loop: LoopStats | None) -> bool:
        """Card periods in the loop; False when the next period is the Python path's to run."""
        process, port, c = self.process, self.port, self.loop
        got = port.handover(list(self._routes))
        if got is None:
            return False
        targets, generation, outbox = got
        out: list[bytes | None] = [None, None]  # this instant's sensed and torque frames, for the loop to write
        for frame in outbox:
            kind = next((k for k, route in enumerate(self._routes) if frame[1:3] == route[:2]), None)
            if kind is None or out[kind] is not None:  # not the loop's two frames: the Python path writes them
                port.take_back(outbox, generation)
                port.flush()
                out = [None, None]
                break
            out[kind] = frame[5]
        c.put_outbox(*out)
        self._to_loop()
        try:
            reason = c.run(until, port._alive, generation, targets[0], targets[1])
        finally:
            self._from_loop(targets, generation)
        process.stats.compiled += record_rows(c.rows(), loop, on_sample)
        if reason == self._tail:
            process._mech_tail(c.resume_t, c.resume_woke, on_sample)
            return True
        return reason in self._done

    def _to_loop(self) -> None:
        p, c, amp, link = self.process, self.loop, self.process.amp, self.process.link
        c.held_ns = self.port.now_ns()
        for name, owner, attr in self._state():
            setattr(c, name, getattr(owner, attr))
        cmd = p._command
        c.has_command = cmd is not None
        if cmd is not None:
            c.cmd_count, c.cmd_flags, c.cmd_resolver = cmd
        c.has_pending = p._pending is not None
        c.pending_t = p._pending or 0.0
        c.base_angle, c.base_velocity, c.base_t = p._base
        latest = link._latest
        c.has_latest = latest is not None
        if latest is not None:
            c.latest_angle, c.latest_velocity = latest
        c.state, c.pending = amp._state, amp._pending
        c.powered = amp.powered
        c.powered_on = 0
        self._power_offs = p.stats.power_offs

    def _from_loop(self, targets: list[Any], generation: int) -> None:
        p, c, amp, link, port = self.process, self.loop, self.process.amp, self.process.link, self.port
        port.resume(c.held_ns)
        outbox = [(frame_targets, gseg, arb, flags, len(data), data)  # with the next wait, as the Python sends'
                  for (gseg, arb, _), flags, frame_targets, data in zip(self._routes, self._flags, targets,
                                                                        c.take_outbox(), strict=True)
                  if data is not None]
        due, later = c.held()
        port.take_back(outbox, generation, due, later)
        for name, owner, attr in self._state():
            setattr(owner, attr, getattr(c, name))
        p._command = (c.cmd_count, c.cmd_flags, c.cmd_resolver) if c.has_command else None
        p._pending = c.pending_t if c.has_pending else None
        p._base = (c.base_angle, c.base_velocity, c.base_t)
        link._latest = (c.latest_angle, c.latest_velocity) if c.has_latest else None
        amp._state, amp._pending = c.state, c.pending
        amp.powered = bool(c.powered)
        for _ in range(c.powered_on):
            log.warning("axis %d: commands again: power on", p.axis)
        for _ in range(p.stats.power_offs - self._power_offs):
            log.warning("axis %d: no command for %d card periods: power off, phases shorted", p.axis, p.watchdog)

    def _state(self) -> tuple[tuple[str, Any, str], ...]:
        """(the loop's member, the object, its attribute) of the state the loop keeps while it runs."""
        p, amp, link, stats = self.process, self.process.amp, self.process.link, self.process.stats
        return (("index", p, "index"), ("quiet", p, "_quiet"), ("has_base", p, "_has_base"),
                ("shaft_frames_seen", p, "_shaft_frames"), ("torque_sum", p, "_torque_sum"),
                ("last_torque", p, "_last_torque"), ("periods", stats, "periods"), ("commands", stats, "commands"),
                ("missed_commands", stats, "missed_commands"), ("bad_frames", stats, "bad_frames"),
                ("shaft_frames", stats, "shaft_frames"), ("torque_frames", stats, "torque_frames"),
                ("power_offs", stats, "power_offs"), ("link_frames", link, "frames"),
                ("link_frames_seen", link, "_frames_seen"), ("link_quiet", link, "quiet"),
                ("current", amp, "current"), ("time", amp, "time"), ("bus_voltage", amp, "bus_voltage"),
                ("bus_current", amp, "bus_current"), ("temperature", amp, "temperature"),
                ("shunt_energy", amp, "shunt_energy"), ("in_period", amp, "_in_period"),
                ("mean_current", amp, "mean_current"))


def shaft_filters(axis: int) -> list[dict[str, int]]:
    """The acceptance filters of axis ``axis``'s amplifier: its command and its shaft state."""
    return [{"can_id": COMMAND_ID_BASE + axis, "can_mask": STD_MASK},
            {"can_id": SHAFT_ID_BASE + axis, "can_mask": STD_MASK}]
