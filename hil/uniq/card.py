"""One UNIQ joint controller card (N80C196KC) as a process (``hil uniq``): its 8 kHz loop between its
amplifier and the global memory (docs/uniq.md, "The system as processes").

Every 125 µs, woken by its amplifier's sensed frame (:mod:`hil.uniq.link`):

1. fill the card's memory structure, the ``sensors`` record of its window (:data:`hil.memory.layout.SENSORS`):
   the motor resolver, the coarse and fine output resolvers, motor temperature, the strain-gauge torque,
   bus voltage and current, the PWM count and regeneration flag it commands, the fault status, the sample
   counter; each store advances the record's sequence number;
2. read its commands from its dual-port RAM (``dpram``: torque, drive mode, velocity command);
3. run current control (:mod:`firmware_models.uniq_current`, §5.1) on the current it just read, or voltage
   control (:mod:`firmware_models.uniq_voltage`, §5.2) with the regeneration routine it was started with
   (``SEED`` as delivered, §7.3, or ``FIXED``);
4. send the PWM command to the amplifier, with the resolver word it commutates from.

The fault status (:class:`hil.memory.UniqFault`): ``TORQUE_LIMIT`` when the torque command exceeds the
motor limit (it is clamped); ``AMPLIFIER_OFF`` when the amplifier says its power is off, when the bus
voltage is below :data:`UNDERVOLTAGE_FRACTION` of the nominal (the bus bleeds down once the supply is
off), or when no sensed frame came for :data:`AMP_LOST_PERIODS` periods (the amplifier is gone: the card
then samples on its own 125 µs grid, reusing the last readings); ``OVER_TEMPERATURE`` above the
paper's 60 °C rise (§3.1); ``REGEN_DROPOUT`` when a torque is commanded and the braking bridge's count
is 0 (the amplifier then produces none, §7.3).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import can

from firmware_models.uniq_current import PWM_MAX, PwmCommand, PwmValues
from firmware_models.uniq_voltage import Q16, RegenRoutine
from hil import compiled, futex
from hil.amplifier import CARD_SAMPLE_PERIOD, GEAR_RATIO
from hil.bus import wire
from hil.bus.shm import NEVER
from hil.bus.timebase import Timebase, timebase_for
from hil.loopstats import LoopStats, record_rows
from hil.memory import DriveMode, MapError, UniqFault
from hil.memory.addrmap import FieldInfo
from hil.memory.records import RecordView, RecordWriter
from hil.uniq.link import (
    COMMAND_LAYOUT,
    SENSED_ID_BASE,
    SENSED_LAYOUT,
    CommandFlag,
    Sensed,
    SensedFlag,
    check_axis,
    command_frame,
    pack_command,
    parse_sensed,
)
from hil.uniq.params import (
    BUS_CURRENT_LSB,
    BUS_VOLTAGE_LSB,
    RESOLVER_LSB,
    STRAIN_LSB,
    TEMPERATURE_LSB,
    TORQUE_LSB,
    AxisParams,
)

log = logging.getLogger("hil.uniq")
#: hil/uniq/_fast.c: UniqCard.run's loop compiled (None: not built, or HIL_PURE_PYTHON)
_fast = compiled.load("hil.uniq._fast")

#: periods without a sensed frame after which the amplifier counts as off (1 ms, as its own watchdog)
AMP_LOST_PERIODS = 8
UNDERVOLTAGE_FRACTION = 0.5  # of the nominal bus voltage: below it the amplifier's supply is off
TEMPERATURE_RISE_LIMIT = 60.0  # K over ambient (§3.1)
TWO_PI = 2.0 * math.pi
WORDS = 1 << 16
STD_MASK = 0x7FF
# sensor words per unit, from the sensor structure's declared scales (multiplied: the 8 kHz path)
_PER_DEGC, _PER_VOLT, _PER_AMP = 1.0 / TEMPERATURE_LSB, 1.0 / BUS_VOLTAGE_LSB, 1.0 / BUS_CURRENT_LSB
# the sample's flags as plain ints (an IntFlag or IntEnum operation costs microseconds at 8 kHz)
_AMPLIFIER_OFF, _TORQUE_LIMIT = UniqFault.AMPLIFIER_OFF.value, UniqFault.TORQUE_LIMIT.value
_REGEN_DROPOUT, _OVER_TEMPERATURE = UniqFault.REGEN_DROPOUT.value, UniqFault.OVER_TEMPERATURE.value
_VOLTAGE = DriveMode.VOLTAGE.value
_REVERSE, _REGEN_SHUNT = CommandFlag.REVERSE.value, (CommandFlag.REGEN | CommandFlag.SHUNT).value
_FAULT_FLAGS: dict[int, UniqFault] = {}
#: the sensor structure's fields as the card writes them each sample, the whole record in its declaration's order
SENSOR_FIELDS = ("motor_resolver", "coarse_resolver", "fine_resolver", "motor_temperature", "strain_torque",
                 "bus_voltage", "bus_current", "fault_status", "pwm", "regenerating", "sample_counter")


def _fault_flags(bits: int) -> UniqFault:
    """``UniqFault(bits)``, each combination built once."""
    flags = _FAULT_FLAGS.get(bits)
    if flags is None:
        flags = _FAULT_FLAGS[bits] = UniqFault(bits)
    return flags


@dataclass
class UniqStats:
    samples: int = 0
    sensed: int = 0  # samples with a fresh sensed frame
    amp_missing: int = 0  # samples without one
    bad_frames: int = 0
    current_samples: int = 0
    voltage_samples: int = 0
    torque_limits: int = 0
    dropouts: int = 0  # samples with REGEN_DROPOUT
    compiled: int = 0  # samples in the compiled loop (hil/uniq/_fast.c)
    compute_s: float = 0.0

    def summary(self) -> str:
        return " ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}" for k, v in asdict(self).items())


class UniqCard:
    """See the module docstring. ``mem``: the global memory opened on the card's side for this card."""

    def __init__(self, bus: can.BusABC, mem: Any, axis: int, params: AxisParams,
                 routine: RegenRoutine = RegenRoutine.SEED, *, period: float = CARD_SAMPLE_PERIOD,
                 amp_lost_after: int = AMP_LOST_PERIODS, timebase: Timebase | None = None) -> None:
        check_axis(axis)
        self.bus = bus
        self.axis = axis
        self.params = params
        self.period = period
        self.amp_lost_after = max(1, amp_lost_after)
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        window = mem.card(axis - 1)
        self._dpram = window.dpram
        self._sensors = RecordWriter(window.sensors)
        if tuple(self._sensors.index) != SENSOR_FIELDS:
            raise MapError(f"{window.sensors.path}: the card writes the fields {', '.join(SENSOR_FIELDS)} in this "
                           f"order, the layout declares {', '.join(self._sensors.index)}")
        start = self._sensors.values
        readings = SENSOR_FIELDS.index("motor_temperature"), SENSOR_FIELDS.index("bus_current") + 1
        self._reading_words = tuple(start[readings[0]:readings[1]])  # the readings' words until the first comes
        self._counter = start[SENSOR_FIELDS.index("sample_counter")]
        self.current = params.current_loop()
        self.voltage = params.voltage_loop(routine)
        self.routine = routine
        self._command = command_frame(axis)
        self._sensed_id = SENSED_ID_BASE + axis
        self._undervoltage = UNDERVOLTAGE_FRACTION * params.bus.supply_voltage
        self._hot = params.motor.ambient + TEMPERATURE_RISE_LIMIT
        self.stats = UniqStats()
        self.last: Sensed | None = None
        self._last_values: PwmValues | None = None  # the last command (PwmCommand's fields)
        self._fault_bits = 0
        self._quiet = 0
        self._last_instant: float | None = None
        # set by stop() from any thread (a bool store is atomic): read every period without the
        # threading.Event.is_set frame
        self._stopped = False
        set_wake = getattr(bus, "set_wake_filters", None)
        if set_wake is not None:
            set_wake([{"can_id": self._sensed_id, "can_mask": STD_MASK}])

    def stop(self) -> None:
        self._stopped = True

    # -- one sample ---------------------------------------------------------------------------------
    @property
    def faults(self) -> UniqFault:
        """The fault status of the last sample (kept as plain bits at 8 kHz, the flags built on asking)."""
        return _fault_flags(self._fault_bits)

    @property
    def last_command(self) -> PwmCommand | None:
        """The last sample's command (kept as a plain tuple at 8 kHz, the dataclass built on asking)."""
        values = self._last_values
        return None if values is None else PwmCommand(*values)

    def sample(self, s: Sensed | None) -> PwmCommand:
        """One 125 µs sample on the amplifier's readings ``s`` (None: none came this period)."""
        self._sample(s)
        command = self.last_command
        assert command is not None  # _sample has just set it
        return command

    def _sample(self, s: Sensed | None) -> None:
        """:meth:`sample` without building its command's dataclass (the 8 kHz path)."""
        stats = self.stats
        stats.samples += 1
        if s is None:
            stats.amp_missing += 1
            self._quiet += 1
            s = self.last
        else:
            stats.sensed += 1
            self._quiet = 0
            self.last = s
        dp = self._dpram.read()
        if s is not None:
            angle, velocity, current = s.angle, s.velocity, s.current
            off = self._quiet >= self.amp_lost_after or not s.powered or s.bus_voltage < self._undervoltage
        else:  # no reading has come yet
            angle = velocity = current = 0.0
            off = True
        # UniqFault bits as a plain int: an IntFlag operation costs microseconds at 8 kHz
        faults = _AMPLIFIER_OFF if off else 0
        if dp.drive_mode == _VOLTAGE:
            cmd = self.voltage.step_values(dp.torque_command, dp.velocity_command)
            stats.voltage_samples += 1
        else:
            cmd = self.current.step_values(dp.torque_command * TORQUE_LSB, current, velocity)
            stats.current_samples += 1
        count, reverse, regen, torque_limit, _saturated = cmd
        if off:
            self.current.reset()  # no integral wind-up against an amplifier that is not there
        if torque_limit:
            faults |= _TORQUE_LIMIT
            stats.torque_limits += 1
        if regen and count == 0 and dp.torque_command != 0:
            faults |= _REGEN_DROPOUT
            stats.dropouts += 1
        floor = math.floor
        if s is not None:
            if s.temperature > self._hot:
                faults |= _OVER_TEMPERATURE
            # the readings rounded to their words and saturated, max(lo, min(hi, w)) written out (8 kHz)
            w = floor(s.temperature * _PER_DEGC + 0.5)
            temperature = w if -32768 <= w <= 32767 else (32767 if w > 0 else -32768)
            w = floor(s.torque * GEAR_RATIO / STRAIN_LSB + 0.5)
            strain = w if -32768 <= w <= 32767 else (32767 if w > 0 else -32768)
            w = floor(s.bus_voltage * _PER_VOLT + 0.5)
            bus_voltage = w if 0 <= w <= 65535 else (65535 if w > 0 else 0)
            w = floor(s.bus_current * _PER_AMP + 0.5)
            bus_current = w if -32768 <= w <= 32767 else (32767 if w > 0 else -32768)
            self._reading_words = temperature, strain, bus_voltage, bus_current
        else:  # their words stay as they were
            temperature, strain, bus_voltage, bus_current = self._reading_words
        resolver = floor((angle % TWO_PI) / RESOLVER_LSB) % WORDS
        joint = ((angle / GEAR_RATIO) % TWO_PI) / RESOLVER_LSB
        coarse = floor(joint)
        self._counter = counter = (self._counter + 1) & 0xFFFFFFFF
        # every field of the record, in SENSOR_FIELDS order (its declaration's, checked at construction)
        self._sensors.values = [resolver, coarse % WORDS, floor((joint - coarse) * WORDS) % WORDS, temperature,
                                strain, bus_voltage, bus_current, faults, count, 1 if regen else 0, counter]
        self._sensors.store()
        pack_command(self._command, count, (_REVERSE if reverse else 0) | (_REGEN_SHUNT if regen else 0), resolver)
        try:
            self.bus.send(self._command)
        except can.CanError:
            log.debug("command frame not sent", exc_info=True)
        self._fault_bits = faults
        self._last_values = cmd

    # -- the loop -----------------------------------------------------------------------------------
    def step(self, on_sample: Callable[[float, float], None] | None = None) -> None:
        """Wait for the amplifier's next sensed frame (by 1.5 periods after the last one: else a sample on
        the card's own grid) and run its sample; ``on_sample(instant, compute_s)``."""
        tb = self.timebase
        last = self._last_instant
        if last is None:
            last = self._last_instant = tb.now() - self.period
        deadline = last + 1.5 * self.period
        sensed: Sensed | None = None
        instant = last + self.period
        while (msg := tb.recv_until(deadline)) is not None:
            sensed = parse_sensed(msg, self.axis)
            if sensed is not None:
                instant = msg.timestamp
                break
            self.stats.bad_frames += 1
        self._finish_step(sensed, instant, on_sample)

    def _finish_step(self, sensed: Sensed | None, instant: float,
                     on_sample: Callable[[float, float], None] | None) -> None:
        t0 = time.perf_counter()
        self._sample(sensed)
        spent = time.perf_counter() - t0
        self.stats.compute_s += spent
        self._last_instant = instant
        if on_sample is not None:
            on_sample(instant, spent)

    def run(self, until: float | None = None, on_sample: Callable[[float, float], None] | None = None, *,
            loop: LoopStats | None = None, compiled: bool = True) -> UniqStats:
        """Card periods until :meth:`stop` or bus time ``until``; after each ``on_sample(instant, compute_s)``,
        or ``loop``'s record. ``compiled``: in hil/uniq/_fast.c's loop where it can run (:class:`CompiledCardLoop`;
        the same frames, words and state, bit for bit); False keeps every period on the Python path."""
        if loop is not None:
            on_sample = loop.record
        fast = CompiledCardLoop.build(self) if compiled else None
        while not self._stopped:
            if until is not None and self.timebase.now() >= until:
                break
            if fast is not None and self._last_instant is not None and fast.run(until, on_sample, loop):
                continue
            self.step(on_sample)
        return self.stats


class CompiledCardLoop:
    """Runs a :class:`UniqCard`'s periods in hil/uniq/_fast.c's ``CardLoop``, a batch of them per call.

    The card keeps its state as the Python path does; each call copies it into the loop and back, and a
    period the loop hands back (several frames waiting, a delayed frame, routes out of date, a torn
    dual-port RAM copy) is the Python path's to run. Built only for a client of a hil ring bus that
    ``HilBus.loop_port`` hands to a loop (timed in lock-step time, or paced: every receive of the loop is
    HilBus.recv_until's on the ring), with hil._native."""

    def __init__(self, card: UniqCard, port: Any, gseg: int) -> None:
        assert _fast is not None
        self.card = card
        self.port = port
        dpram: RecordView = card._dpram
        writer = card._sensors
        dp_fields = {f.name: f for f in dpram._spec.value_fields}
        sensor_fields = writer._spec.value_fields
        current = card.current
        if current.p.period != card.period:
            raise ValueError("the current loop's period is not the card's")
        voltage = card.voltage.p
        msg = card._command
        self._route = (gseg, msg.arbitration_id, bool(msg.is_extended_id))
        self._flags = wire.frame_flags(msg)
        self._done, self._handed = (_fast.R_BATCH, _fast.R_UNTIL), _fast.R_SAMPLE
        self._due_max = _fast.DUE_MAX
        self.loop = _fast.CardLoop(
            base=port.shared.base, index=port.index, tid=futex.thread_id(), never=NEVER, sensed_id=card._sensed_id,
            extended_flag=wire.EXTENDED, command_gseg=gseg, command_arb=msg.arbitration_id,
            command_flags=self._flags, memory=dpram._mm, dpram=(dpram._a, dpram._b),
            dp_torque=_field(dp_fields["torque_command"]), dp_mode=_field(dp_fields["drive_mode"]),
            dp_velocity=_field(dp_fields["velocity_command"]), sensors=(writer._a, writer._b),
            sensor_seq=_field(sensor_fields[0]), sensor_fields=[_field(f) for f in sensor_fields[1:]],
            card=(card.period, card._undervoltage, card._hot, GEAR_RATIO, STRAIN_LSB, _PER_DEGC, _PER_VOLT,
                  _PER_AMP, RESOLVER_LSB, TWO_PI, TORQUE_LSB, card.amp_lost_after, _VOLTAGE, WORDS),
            flags=(_AMPLIFIER_OFF, _TORQUE_LIMIT, _REGEN_DROPOUT, _OVER_TEMPERATURE, _REVERSE, _REGEN_SHUNT, PWM_MAX,
                   SensedFlag.POWERED.value),
            current=(current._tau_limit, current._amps_per_torque, current._adc_lsb, current._ki_t,
                     current._integral_limit, current._kp, current._ke, current._v_bus, current._code_max),
            voltage=(voltage.kv, voltage.kt, voltage.kr, voltage.tau_small, voltage.tau_limit,
                     voltage.routine is RegenRoutine.SEED, Q16),
            late_after=card.period)

    @classmethod
    def build(cls, card: UniqCard) -> CompiledCardLoop | None:
        """The compiled loop for ``card``, or None where only the Python path runs."""
        if _fast is None:
            return None
        loop_port = getattr(card.bus, "loop_port", None)  # a HilBus: a timed client in lock-step, or paced
        port = loop_port() if loop_port is not None else None
        if port is None or card.timebase is not card.bus:
            return None
        if card._sensors._wake or getattr(card._sensors, "_store", None) is None:
            return None  # a doorbell record, or the Python store asked for
        if card._dpram._mm is not card._sensors._mm:
            return None
        if SENSED_LAYOUT.format != _fast.SENSED_FORMAT or COMMAND_LAYOUT.format != _fast.COMMAND_FORMAT:
            return None  # a layout the loop was not written for
        bus: Any = card.bus  # a HilBus (its _port says so)
        channel = card._command.channel
        gseg = bus._segment_ids[bus._segment_index.get(channel, 0) if channel is not None else 0]
        return cls(card, port, gseg)

    def run(self, until: float | None, on_sample: Callable[[float, float], None] | None,
            loop: LoopStats | None) -> bool:
        """Card periods in the loop; False when the next period is the Python path's to run."""
        card, port, c = self.card, self.port, self.loop
        due = port.take_due(self._due_max) if port.ready else []  # paced: a card behind its amplifier
        got = port.handover([self._route])
        if got is None:
            port.take_back([], 0, due)
            return False
        c.put_due(due)
        (targets,), generation, outbox = got
        if len(outbox) == 1 and outbox[0][2] == self._route[1]:
            c.put_command(outbox[0][5])  # this instant's command, written with the loop's first wait
        elif outbox:
            port.take_back(outbox, generation)
            port.flush()
        self._to_loop()
        try:
            reason = c.run(until, port._alive, generation, targets)
        finally:
            self._from_loop(targets, generation)
        card.stats.compiled += record_rows(c.rows(), loop, on_sample)
        if reason == self._handed:  # received in C, sampled in Python
            values, powered, instant = c.handed()
            sensed = None if values is None else Sensed._make((*values[:7], powered, values[7]))
            card._finish_step(sensed, instant, loop.record if loop is not None else on_sample)
            return True
        return reason in self._done

    def _to_loop(self) -> None:
        card, c = self.card, self.loop
        c.held_ns = self.port.now_ns()
        c.integral, c.last_reading = card.current.integral, card.current.last_reading
        for name, attr in _STATE:
            setattr(c, name, getattr(card, attr))
        c.words_temperature, c.words_strain, c.words_bus_voltage, c.words_bus_current = card._reading_words
        s = card.last
        c.last = None if s is None else (*s[:7], s.mean_current, s.powered)
        for name in _STATS:
            setattr(c, name, getattr(card.stats, name))
        c.has_out = 0

    def _from_loop(self, targets: tuple[tuple[int, int], ...], generation: int) -> None:
        card, c, port = self.card, self.loop, self.port
        port.resume(c.held_ns)
        command = c.take_command()
        outbox = []
        if command is not None:  # it goes with the next wait, as the Python send's would
            gseg, arb, _ = self._route
            outbox.append((targets, gseg, arb, self._flags, len(command), command))
        due, _ = c.held()
        port.take_back(outbox, generation, due)
        card.current.integral, card.current.last_reading = c.integral, c.last_reading
        for name, attr in _STATE:
            setattr(card, attr, getattr(c, name))
        card._reading_words = (c.words_temperature, c.words_strain, c.words_bus_voltage, c.words_bus_current)
        last = c.last
        card.last = None if last is None else Sensed._make((*last[:7], last[8], last[7]))
        for name in _STATS:
            setattr(card.stats, name, getattr(c, name))
        if c.has_out:
            card._last_values = (c.out_count, bool(c.out_reverse), bool(c.out_regen), bool(c.out_limit),
                                 bool(c.out_saturated))


#: the card's state the compiled loop keeps while it runs: (its name there, the UniqCard attribute)
_STATE = (("last_instant", "_last_instant"), ("counter", "_counter"), ("quiet", "_quiet"),
          ("fault_bits", "_fault_bits"))
_STATS = ("samples", "sensed", "amp_missing", "bad_frames", "current_samples", "voltage_samples", "torque_limits",
          "dropouts", "compute_s")


def _field(f: FieldInfo) -> tuple[int, int, bool]:
    """A record field for the compiled loop: (byte offset in the record, size, signed)."""
    if f.fmt not in ("b", "B", "h", "H", "i", "I", "q", "Q"):
        raise ValueError(f"{f.name}: a {f.fmt!r} field is not an integer the compiled loop reads")
    return f.offset, f.size, f.fmt.islower()
