"""The CSA12-style servo drive as a CANopen CiA 402 node.

:class:`DriveNode` is the drive's logic on top of :class:`~hil.canopen.node.CanopenSlave`: the
power state machine (:mod:`hil.servo_drive.cia402`), the alarms, and the drive physics run once per
SYNC. :class:`ServoDrive` adds the bus: it opens nothing itself (give it a python-can bus), reads
frames with ``hil.bus.timebase_for(bus).recv_until(deadline)`` so the same loop runs paced and
lock-step, and stops on :meth:`ServoDrive.stop` (thread-safe; the CLI calls it on SIGTERM).

Per SYNC (period T = 0x1006): apply the latched synchronous RPDOs (controlword, D/A code,
targets), read the latest shaft state from the :class:`~hil.servo_drive.link.ShaftLink`, update
encoder counts / velocity / speed-monitor voltage, check the alarms, run the speed loop (speed
modes and quick stop) and the first-order current loop, send the motor torque Kt*i to the link,
then the base class transmits the TPDOs.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields

import can

from hil.bus.timebase import Timebase, timebase_for
from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.node import CanopenSlave, ErrorRegister, NmtState
from hil.canopen.od import Entry, Value
from hil.canopen.pdo import PdoChannel
from hil.errors import ConfigError
from hil.servo_drive import objects as o
from hil.servo_drive.alarms import Alarm, ErrorCode, TimeoutCause
from hil.servo_drive.cia402 import TRANSITIONS, Command, State, Statusword, Transition, decode
from hil.servo_drive.link import InertiaLoad, ShaftLink

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
#: s without a new shaft state (after there was one) before the encoder alarm: the plant is gone. Far
#: above a paced system's longest stall seen (RT throttling, ~75 ms), far below a restart (seconds).
SHAFT_LOST_AFTER = 0.2
RPM_PER_RAD_S = 60.0 / TWO_PI
STANDSTILL_FRACTION = 0.01  # of max speed: the fault reaction / quick stop ends below this
TORQUE_REACHED_FRACTION = 0.02  # of rated current: "target reached" in the torque modes
WARNING_FRACTION = 0.9  # of an alarm threshold: statusword bit 7
PARAM_INDICES = frozenset(p.index for p in o.PARAMS)
# statusword bits as plain ints for the per-SYNC path
SW_REMOTE = int(Statusword.REMOTE)
SW_VOLTAGE_ENABLED = int(Statusword.VOLTAGE_ENABLED)
SW_WARNING = int(Statusword.WARNING)
SW_TARGET_REACHED = int(Statusword.TARGET_REACHED)
SW_INTERNAL_LIMIT = int(Statusword.INTERNAL_LIMIT)
SW_FOLLOWS_COMMAND = int(Statusword.FOLLOWS_COMMAND)
# the per-SYNC path compares enum members by identity or in tuples (no hashing: Enum.__hash__ is Python)
CYCLIC_MODES = (o.Mode.CYCLIC_SYNC_TORQUE, o.Mode.CYCLIC_SYNC_VELOCITY)
SPEED_MODES = tuple(m for m in o.Mode if m.speed_controlled)
ANALOG_CURRENT, ANALOG_SPEED = o.Mode.ANALOG_CURRENT, o.Mode.ANALOG_SPEED
CYCLIC_SYNC_TORQUE = o.Mode.CYCLIC_SYNC_TORQUE
POWERED_STATES = tuple(s for s in State if s.power_enabled)
OPERATION_ENABLED, QUICK_STOP_ACTIVE = State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE
FAULT_REACTION_ACTIVE = State.FAULT_REACTION_ACTIVE
#: the alarms in declaration order (the order they trip in when found at the same SYNC), one bit each
ALARMS = tuple(Alarm)
ALARM_BIT = {a: 1 << i for i, a in enumerate(ALARMS)}
BIT_ENCODER, BIT_OVER_SPEED = ALARM_BIT[Alarm.ENCODER], ALARM_BIT[Alarm.OVER_SPEED]
BIT_OVER_CURRENT, BIT_FOLLOWING_ERROR = ALARM_BIT[Alarm.OVER_CURRENT], ALARM_BIT[Alarm.FOLLOWING_ERROR]
BIT_COMMAND_TIMEOUT = ALARM_BIT[Alarm.COMMAND_TIMEOUT]
DAC_V_PER_CODE = o.DAC_FULL_SCALE_V / 2048
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1
# store keys of the per-SYNC path, built once
K_POSITION_ACTUAL = (o.POSITION_ACTUAL, 0)
K_ENCODER_COUNTER = (o.ENCODER_COUNTER, 0)
K_VELOCITY_ACTUAL = (o.VELOCITY_ACTUAL, 0)
K_SPEED_MONITOR = (o.SPEED_MONITOR, 0)
K_ANALOG_COMMAND = (o.ANALOG_COMMAND, 0)
K_TARGET_TORQUE = (o.TARGET_TORQUE, 0)
K_TARGET_VELOCITY = (o.TARGET_VELOCITY, 0)
K_TORQUE_ACTUAL = (o.TORQUE_ACTUAL, 0)
K_CURRENT_ACTUAL = (o.CURRENT_ACTUAL, 0)
K_CURRENT_MONITOR = (o.CURRENT_MONITOR, 0)
K_QUICK_STOP_OPTION = (o.QUICK_STOP_OPTION, 0)
K_VELOCITY_WINDOW = (o.VELOCITY_WINDOW, 0)
K_STATUSWORD = (o.STATUSWORD, 0)
K_MODES_DISPLAY = (o.MODES_DISPLAY, 0)
K_CONTROLWORD = (o.CONTROLWORD, 0)
K_MODES_OF_OPERATION = (o.MODES_OF_OPERATION, 0)


@dataclass
class DriveParams:
    """The 0x2000.. parameters as floats/ints, refreshed from the store when one is written."""

    rated_current: float = 0.0
    peak_current: float = 0.0
    torque_constant: float = 0.0
    speed_monitor_scale: float = 0.0
    encoder_lines: int = 0
    quadrature: int = 0
    overcurrent_threshold: float = 0.0
    overspeed_threshold: float = 0.0
    following_error_threshold: float = 0.0
    following_error_time: int = 0
    command_timeout: int = 0
    current_bandwidth: float = 0.0
    speed_kp: float = 0.0
    speed_ki: float = 0.0
    analog_current_scale: float = 0.0
    analog_speed_scale: float = 0.0
    max_speed: float = 0.0
    rotor_inertia: float = 0.0
    fault_reaction_time: int = 0
    main_power: int = 0

    @classmethod
    def from_store(cls, values: dict[tuple[int, int], Value]) -> DriveParams:
        kwargs = {}
        for f in fields(cls):
            p = o.PARAM_BY_KEY[f.name]
            kwargs[f.name] = values[(p.index, p.subindex)]
        return cls(**kwargs)  # type: ignore[arg-type]

    @property
    def counts_per_rev(self) -> int:
        return self.encoder_lines * self.quadrature


@dataclass
class DriveCounters:
    commands_ignored: int = 0
    dac_clamped: int = 0
    commands_refused: int = 0


def parse_params(pairs: list[str] | None) -> dict[tuple[int, int], Value]:
    """``key=value`` (a :data:`~hil.servo_drive.objects.PARAMS` key, ``cycle_period``,
    ``heartbeat`` or ``0xINDEX[:SUB]``) to store values, checked against the declaration."""
    out: dict[tuple[int, int], Value] = {}
    for pair in pairs or []:
        key, eq, text = pair.partition("=")
        key = key.strip()
        if not eq:
            raise ConfigError(f"--param {pair!r}: expected key=value")
        if key in o.PARAM_BY_KEY:
            p = o.PARAM_BY_KEY[key]
            where = (p.index, p.subindex)
        elif key in o.COMM_PARAMS:
            where = o.COMM_PARAMS[key]
        else:
            try:
                index, _, sub = key.partition(":")
                where = (int(index, 0), int(sub, 0) if sub else 0)
            except ValueError:
                known = ", ".join([*o.PARAM_BY_KEY, *o.COMM_PARAMS])
                raise ConfigError(f"--param {key!r}: unknown; known: {known} or 0xINDEX[:SUB]") from None
        try:
            entry = o.DRIVE_OD.entry(*where)
            if not entry.access.writable:
                raise ConfigError(f"--param {key!r}: {entry.name} is {entry.access.value}")
            value: Value = float(text) if entry.dtype.is_float else int(text, 0)
            entry.check(value)
        except (SdoAbort, ValueError) as exc:
            raise ConfigError(f"--param {pair!r}: {exc}") from None
        out[where] = value
    return out


class DriveNode(CanopenSlave):
    """The drive's CANopen node and physics, without any I/O loop (frames go to ``send``)."""

    def __init__(
        self,
        node_id: int,
        send: Callable[[can.Message], None],
        link: ShaftLink | None = None,
        axis: int | None = None,
        params: dict[tuple[int, int], Value] | None = None,
    ) -> None:
        self.axis = node_id if axis is None else axis
        # the serial number is the axis: an override, so it survives reset communication too
        super().__init__(o.DRIVE_OD, node_id, send, {(0x1018, 4): self.axis, **(params or {})})
        self.link = link if link is not None else InertiaLoad(self.axis, 3e-4)
        self.drive_counters = DriveCounters()
        self.transitions: deque[Transition] = deque(maxlen=256)
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.alarms: list[Alarm] = []  # latched, in order of occurrence
        self.held: set[Alarm] = set()  # injected causes that stay until released
        self.causes: set[Alarm] = set()  # causes present at the last SYNC (detected or held)
        self._maps_command: dict[int, tuple[list[Entry], bool]] = {}  # RPDO number -> (entries, maps a command)
        self._init_application()

    # --- API -------------------------------------------------------------------------------------
    def inject(self, alarm: Alarm, hold: bool = False) -> None:
        """Trip ``alarm`` now; with ``hold`` its cause stays until :meth:`release`."""
        if hold:
            self.held.add(alarm)
            self.causes.add(alarm)
        self._trip(alarm, 0)

    def release(self, alarm: Alarm) -> None:
        """Remove a held cause (the alarm stays latched until a servo reset)."""
        self.held.discard(alarm)
        self.causes.discard(alarm)

    @property
    def statusword(self) -> int:
        return self.store.get_int(o.STATUSWORD)

    @property
    def mode(self) -> o.Mode:
        return self._mode

    # --- application state -----------------------------------------------------------------------
    def _init_application(self) -> None:
        self._dynamic_bits = 0
        self._mode = o.Mode(self.store.get_int(o.MODES_OF_OPERATION))
        self.p = DriveParams.from_store(self.store.values)
        self._params_dirty = False
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.transitions.clear()
        self.transitions.append(Transition.POWER_ON)
        self.alarms.clear()
        self.causes = set(self.held)
        self.current = 0.0
        self.current_command = 0.0
        self.speed_command = 0.0  # rpm
        self.integral = 0.0
        self.limited = False
        self.velocity_rpm = 0.0
        self.last_angle = 0.0
        self.previous_controlword = 0
        self._following_count = 0
        self._syncs_since_command = 0
        self._last_sync: float | None = None
        self._reaction_count = 0
        self._encoder_ok = True
        self._refresh_derived()
        self._update_statusword()

    def _on_reset_application(self) -> None:
        self._init_application()

    def _refresh_derived(self) -> None:
        self.store[(o.RATED_TORQUE, 0)] = max(0, round(self.p.torque_constant * self.p.rated_current * 1000))
        self._dt = self.store.get_int(o.CYCLE_PERIOD) * 1e-6
        self._shaft_lost_syncs = max(1, round(SHAFT_LOST_AFTER / self._dt)) if self._dt > 0 else 1
        self._alpha = 1.0 - math.exp(-TWO_PI * self.p.current_bandwidth * self._dt)
        self._counts_per_rev = self.p.counts_per_rev

    def _on_nmt(self, old: NmtState, new: NmtState) -> None:
        self._params_dirty = True  # a reset communication may have restored 0x1006
        if self.state is State.NOT_READY_TO_SWITCH_ON and new is not NmtState.INITIALISING:
            self._go(State.SWITCH_ON_DISABLED, Transition.SELF_TEST_DONE)

    # --- object access hooks ---------------------------------------------------------------------
    def _on_write(self, entry: Entry, value: Value) -> Value:
        key = entry.key
        if key == K_CONTROLWORD:
            assert isinstance(value, int)
            self._controlword(value)
        elif key in o.COMMAND_OBJECTS:
            assert isinstance(value, int)
            if self.state is not State.OPERATION_ENABLED:
                if value != 0:
                    self.drive_counters.commands_ignored += 1
                    raise SdoAbort(AbortCode.DEVICE_STATE, "command before servo-on: ignored")
                return 0
            self._syncs_since_command = 0
            if key == K_ANALOG_COMMAND and not o.DAC_MIN <= value <= o.DAC_MAX:
                self.drive_counters.dac_clamped += 1
                value = min(max(value, o.DAC_MIN), o.DAC_MAX)
        elif key == K_MODES_OF_OPERATION:
            assert isinstance(value, int)
            try:
                mode = o.Mode(value)
            except ValueError:
                raise SdoAbort(AbortCode.VALUE_RANGE, f"mode {value} not supported") from None
            self.store[K_MODES_DISPLAY] = int(mode)
            self._mode = mode
            self.integral = 0.0
        elif key == K_QUICK_STOP_OPTION and value not in (2, 6):
            raise SdoAbort(AbortCode.VALUE_RANGE, "quick stop option code 2 or 6")
        elif entry.index == o.ALARM_CONTROL and entry.subindex in (1, 2, 3):
            assert isinstance(value, int)
            if value:
                alarm = Alarm.by_number(value)
                if entry.subindex == 3:
                    self.release(alarm)
                else:
                    self.inject(alarm, hold=entry.subindex == 2)
        elif entry.index in PARAM_INDICES or entry.index == o.CYCLE_PERIOD:
            self._params_dirty = True
        return value

    def _on_read(self, entry: Entry) -> Value:
        if entry.index == o.ALARM_CONTROL:
            if entry.subindex == 4:
                return sum(1 << (a.number - 1) for a in self.causes)
            if entry.subindex == 5:
                return self.alarms[0].number if self.alarms else 0
        if entry.index == o.COUNTERS:
            c, d = self.counters, self.drive_counters
            sdo = self.sdo.counters
            live = {1: d.commands_ignored, 2: c.bad_frames + sdo.malformed, 3: c.pdo_length_errors,
                    4: sdo.aborts_sent, 5: d.dac_clamped, 6: c.syncs, 7: c.internal_errors, 8: d.commands_refused}
            return live.get(entry.subindex, 0) & 0xFFFFFFFF
        return super()._on_read(entry)

    def _on_rpdo(self, pdo: PdoChannel, now: float) -> None:
        if self.state is OPERATION_ENABLED:
            # does this RPDO map a command object? Kept per channel with the mapping it was computed
            # for (holding the list keeps its identity unique): a remap compiles a new entry list
            known = self._maps_command.get(pdo.number)
            if known is None or known[0] is not pdo.entries:
                known = self._maps_command[pdo.number] = (pdo.entries,
                                                          any(e.key in o.COMMAND_OBJECTS for e in pdo.entries))
            if known[1]:
                self._syncs_since_command = 0

    # --- the state machine -----------------------------------------------------------------------
    def _controlword(self, value: int) -> None:
        command = decode(value, self.previous_controlword)
        self.previous_controlword = value
        if command is None:
            return
        if command is Command.FAULT_RESET:
            if self.state is State.FAULT:
                self._fault_reset()
            return
        target = TRANSITIONS.get((self.state, command))
        if target is None:
            if (self.state, command) not in _IDLE:
                self.drive_counters.commands_refused += 1
            return
        state, numbers = target
        if Transition.SWITCH_ON in numbers and not self.p.main_power:
            self.drive_counters.commands_refused += 1
            return
        for number in numbers:
            self.transitions.append(number)
        self._go(state, None)

    def _go(self, state: State, transition: Transition | None) -> None:
        if transition is not None:
            self.transitions.append(transition)
        old, self.state = self.state, state
        self._dynamic_bits = 0  # recomputed at the next SYNC
        if old is State.OPERATION_ENABLED and state is not State.OPERATION_ENABLED:
            for key in o.COMMAND_OBJECTS:
                self.store[key] = 0
        if state is State.OPERATION_ENABLED and old is not State.OPERATION_ENABLED:
            self._syncs_since_command = 0
            self._following_count = 0
            self.integral = 0.0
            if self._last_sync is None:
                self._last_sync = self._now
        if not state.power_enabled:
            self.current = 0.0
            self.integral = 0.0
        if state in (State.FAULT_REACTION_ACTIVE, State.QUICK_STOP_ACTIVE):
            self._reaction_count = 0
        self._update_statusword()

    def _fault_reset(self) -> None:
        if any(a in self.causes for a in self.alarms):
            return  # the cause is still there: stay in FAULT
        self.alarms.clear()
        self.store[(0x1001, 0)] = 0
        self.store[(o.ERROR_CODE, 0)] = 0
        self.emcy(ErrorCode.NO_ERROR)
        self._go(State.SWITCH_ON_DISABLED, Transition.FAULT_RESET)

    def _trip(self, alarm: Alarm, detail: int) -> None:
        if alarm in self.alarms:
            return  # one EMCY per event: a latched alarm does not repeat
        self.alarms.append(alarm)
        register = self.store.get_int(0x1001) | ErrorRegister.GENERIC | alarm.value.register
        self.store[(0x1001, 0)] = register
        self.store[(o.ERROR_CODE, 0)] = int(alarm.code)
        log.info("node %d: alarm %s (%s)", self.node_id, alarm.value.text, detail)
        self.emcy(alarm.code, bytes([alarm.number]) + detail.to_bytes(4, "little"))
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        reacts = self.state.power_enabled and alarm is not Alarm.ENCODER and self.p.fault_reaction_time > 0
        self._go(State.FAULT_REACTION_ACTIVE, Transition.FAULT_DETECTED)
        if not reacts:
            self._go(State.FAULT, Transition.FAULT_REACTION_DONE)

    def _update_statusword(self) -> None:
        state = self.state
        word: int = state.value
        if state is not State.NOT_READY_TO_SWITCH_ON:
            word |= SW_REMOTE
            if self.p.main_power:
                word |= SW_VOLTAGE_ENABLED
        values = self.store.values
        values[K_STATUSWORD] = word | self._dynamic_bits
        values[K_MODES_DISPLAY] = int(self._mode)

    _dynamic_bits = 0

    # --- timers ----------------------------------------------------------------------------------
    def _sync_deadline(self) -> float | None:
        if self.state is not State.OPERATION_ENABLED or not self.p.command_timeout or self._last_sync is None:
            return None
        return self._last_sync + self.p.command_timeout * self._dt

    def _hook_deadline(self) -> float | None:
        return self._sync_deadline()

    def _on_poll(self, now: float) -> None:
        deadline = self._sync_deadline()
        if deadline is not None and now >= deadline:
            self._trip(Alarm.COMMAND_TIMEOUT, TimeoutCause.NO_SYNC)
            if self.state is State.FAULT_REACTION_ACTIVE:  # no SYNC, no time base: no ramp
                self._go(State.FAULT, Transition.FAULT_REACTION_DONE)
            self.link.send_torque(0.0, self._dt)

    # --- the physics, every SYNC -----------------------------------------------------------------
    # One SYNC is six phases in this order: sense, targets, control, alarms, actuate, status. They
    # pass plain floats and an int of alarm bits (ALARM_BIT) and read the store's dict directly
    # with the prebuilt keys K_*: no per-SYNC sets, enum hashing or store method calls.

    def _on_sync(self, now: float) -> None:
        self._last_sync = now
        if self._params_dirty:
            self._params_dirty = False
            self.p = DriveParams.from_store(self.store.values)
            self._refresh_derived()
        found, velocity = self._sense()
        state = self.state
        speed_target, current_target, found = self._targets(state, found)
        found = self._control(state, velocity, speed_target, current_target, found)
        self._alarms(found)
        self._actuate()
        self._status(velocity)

    def _sense(self) -> tuple[int, float]:
        """Latch the shaft state: encoder counts, velocity, speed monitor; encoder and over-speed alarms."""
        p, values = self.p, self.store.values
        found = 0
        shaft = self.link.latest()
        if self.link.lost(self._shaft_lost_syncs):
            found = BIT_ENCODER  # frozen feedback: the mechanics (plant) went away
        elif shaft is not None:
            if math.isfinite(shaft.angle) and math.isfinite(shaft.velocity):
                self.last_angle = shaft.angle
                self.velocity_rpm = shaft.velocity * RPM_PER_RAD_S
            else:
                found = BIT_ENCODER
        velocity = self.velocity_rpm
        counts = math.floor(self.last_angle / TWO_PI * self._counts_per_rev)
        values[K_POSITION_ACTUAL] = ((counts + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)
        values[K_ENCODER_COUNTER] = counts & (o.COUNTER_MODULUS - 1)
        values[K_VELOCITY_ACTUAL] = _clamp(round(velocity), I32_MIN, I32_MAX)
        values[K_SPEED_MONITOR] = _clamp(round(velocity * p.speed_monitor_scale * 1000.0), -o.MONITOR_LIMIT_MV,
                                         o.MONITOR_LIMIT_MV)
        if abs(velocity) > p.overspeed_threshold:
            found |= BIT_OVER_SPEED
        return found, velocity

    def _targets(self, state: State, found: int) -> tuple[float | None, float, int]:
        """(speed target rpm or None, current target A, alarm bits) from the mode and the latched commands."""
        p, values = self.p, self.store.values
        if state is OPERATION_ENABLED:
            self._syncs_since_command += 1
            if p.command_timeout and self._syncs_since_command > p.command_timeout:
                found |= BIT_COMMAND_TIMEOUT
            mode = self._mode
            if mode is ANALOG_CURRENT:
                return None, values[K_ANALOG_COMMAND] * DAC_V_PER_CODE * p.analog_current_scale, found  # type: ignore[operator]
            if mode is CYCLIC_SYNC_TORQUE:
                return None, values[K_TARGET_TORQUE] / 1000.0 * p.rated_current, found  # type: ignore[operator]
            if mode is ANALOG_SPEED:
                return values[K_ANALOG_COMMAND] * DAC_V_PER_CODE * p.analog_speed_scale, 0.0, found  # type: ignore[operator]
            return float(values[K_TARGET_VELOCITY]), 0.0, found
        if state is QUICK_STOP_ACTIVE or state is FAULT_REACTION_ACTIVE:
            return 0.0, 0.0, found
        return None, 0.0, found

    def _control(self, state: State, velocity: float, speed_target: float | None, current_target: float,
                 found: int) -> int:
        """The speed loop (PI, conditional integration), the current limit and the first-order current
        loop; over-current and following-error alarms."""
        p = self.p
        self.limited = False
        if state in POWERED_STATES:
            if speed_target is not None:
                if abs(speed_target) > p.max_speed:
                    speed_target = math.copysign(p.max_speed, speed_target)
                    self.limited = True
                error = (speed_target - velocity) / RPM_PER_RAD_S
                current_target = p.speed_kp * error + self.integral
                if abs(current_target) < p.peak_current:  # conditional integration: no windup
                    self.integral += p.speed_ki * error * self._dt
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
        if state is OPERATION_ENABLED and self._mode in SPEED_MODES and speed_target is not None:
            if abs(speed_target - velocity) > p.following_error_threshold:
                self._following_count += 1
                if self._following_count >= p.following_error_time:
                    found |= BIT_FOLLOWING_ERROR
            else:
                self._following_count = 0
        else:
            self._following_count = 0
        return found

    def _alarms(self, found: int) -> None:
        """The causes of this SYNC (found plus held); trip each found alarm in declaration order."""
        held = self.held
        if found:
            self.causes = {a for a in ALARMS if found & ALARM_BIT[a]} | held
            for alarm in ALARMS:
                if found & ALARM_BIT[alarm]:
                    self._trip(alarm, TimeoutCause.NO_COMMAND if alarm is Alarm.COMMAND_TIMEOUT else 0)
        elif held:
            self.causes = set(held)
        elif self.causes:
            self.causes = set()
        if (found & BIT_ENCODER or (held and Alarm.ENCODER in held)) and self.state in POWERED_STATES:
            self.current = 0.0

    def _actuate(self) -> None:
        """The motor torque Kt*i to the shaft link; torque, current and current-monitor actual values."""
        p, values = self.p, self.store.values
        torque = p.torque_constant * self.current if self.state in POWERED_STATES else 0.0
        self.link.send_torque(torque, self._dt)
        per_mille = _clamp(round(self.current / (p.rated_current or 1.0) * 1000.0), -32768, 32767)
        values[K_TORQUE_ACTUAL] = per_mille
        values[K_CURRENT_ACTUAL] = per_mille
        values[K_CURRENT_MONITOR] = _clamp(round(self.current * 1000.0), -32768, 32767)

    def _status(self, velocity: float) -> None:
        """Transitions 14 (fault reaction done) and 12 (quick stop done, option 2); the statusword's
        dynamic bits (internal limit, warning, target reached, follows command)."""
        p, values = self.p, self.store.values
        standstill = abs(velocity) <= STANDSTILL_FRACTION * p.max_speed
        state = self.state
        if state is FAULT_REACTION_ACTIVE:
            self._reaction_count += 1
            if standstill or self._reaction_count >= p.fault_reaction_time:
                self._go(State.FAULT, Transition.FAULT_REACTION_DONE)
        elif state is QUICK_STOP_ACTIVE and standstill and values[K_QUICK_STOP_OPTION] == 2:
            self._go(State.SWITCH_ON_DISABLED, Transition.QUICK_STOP_DISABLE)
        state = self.state
        bits = SW_INTERNAL_LIMIT if self.limited else 0
        if (abs(velocity) > WARNING_FRACTION * p.overspeed_threshold
                or abs(self.current) > WARNING_FRACTION * p.overcurrent_threshold or not p.main_power):
            bits |= SW_WARNING
        if state is OPERATION_ENABLED:
            mode = self._mode
            if mode in SPEED_MODES:
                reached = abs(self.speed_command - velocity) <= values[K_VELOCITY_WINDOW]  # type: ignore[operator]
            else:
                reached = abs(self.current_command - self.current) <= TORQUE_REACHED_FRACTION * (p.rated_current or 1.0)
            if reached:
                bits |= SW_TARGET_REACHED
            if mode in CYCLIC_MODES:
                bits |= SW_FOLLOWS_COMMAND
        elif state is QUICK_STOP_ACTIVE and standstill:
            bits |= SW_TARGET_REACHED
        self._dynamic_bits = bits
        self._update_statusword()


def _clamp(v: int, lo: int, hi: int) -> int:
    """``max(lo, min(hi, v))`` for ints."""
    return hi if v > hi else lo if v < lo else v


_IDLE = frozenset(
    # commands that keep the state by design (not counted as refused)
    {(State.SWITCH_ON_DISABLED, Command.DISABLE_VOLTAGE), (State.SWITCH_ON_DISABLED, Command.QUICK_STOP),
     (State.READY_TO_SWITCH_ON, Command.SHUTDOWN), (State.SWITCHED_ON, Command.SWITCH_ON),
     (State.OPERATION_ENABLED, Command.ENABLE_OPERATION), (State.QUICK_STOP_ACTIVE, Command.QUICK_STOP),
     (State.FAULT, Command.DISABLE_VOLTAGE), (State.FAULT, Command.QUICK_STOP),
     (State.FAULT, Command.SHUTDOWN), (State.FAULT, Command.SWITCH_ON), (State.FAULT, Command.ENABLE_OPERATION)}
)


class ServoDrive(DriveNode):
    """A drive node on a python-can bus, with its own receive loop.

    ``ServoDrive(bus, node_id).run()`` serves until :meth:`stop`; ``step()`` runs one iteration
    (for callers with their own loop).
    """

    SLICE = 0.05  # s of bus time between checks of the stop flag

    def __init__(
        self,
        bus: can.BusABC,
        node_id: int,
        link: ShaftLink | None = None,
        axis: int | None = None,
        params: dict[tuple[int, int], Value] | None = None,
        timebase: Timebase | None = None,
    ) -> None:
        self.bus = bus
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self._stop = threading.Event()
        self._calls: queue.SimpleQueue[Callable[[DriveNode], None]] = queue.SimpleQueue()
        self._filtered: tuple[tuple[int, ...], tuple[bool, ...]] | None = None
        super().__init__(node_id, bus.send, link, axis, params)

    def _update_filters(self) -> None:
        """Keep the bus's acceptance filter on what this node listens to (it changes with PDO
        remapping and NMT resets); other nodes' traffic then never reaches, or wakes, the drive."""
        ids = self.accepted_ids() + self.link.accepted_ids()
        key = (ids, tuple(r.valid and r.synchronous for r in self.rpdos))  # a changed transmission type too
        if key != self._filtered:
            self._filtered = key
            self.bus.set_filters([{"can_id": i, "can_mask": 0x7FF} for i in ids])
            set_wake = getattr(self.bus, "set_wake_filters", None)  # the hil bus: see docs/architecture.md
            if set_wake is not None:
                # a synchronous RPDO is applied at the next SYNC and the shaft state comes with SYNC:
                # neither needs to wake the drive before then
                later = {r.cob_id for r in self.rpdos if r.valid and r.synchronous} | set(self.link.accepted_ids())
                set_wake([{"can_id": i, "can_mask": 0x7FF} for i in ids if i not in later])

    def call_soon(self, fn: Callable[[DriveNode], None]) -> None:
        """Run ``fn(drive)`` in the drive's loop (thread-safe; e.g. ``lambda d: d.inject(alarm)``)."""
        self._calls.put(fn)

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    def step(self, on_wake: Callable[[], None] | None = None,
             on_sample: Callable[[float], None] | None = None) -> None:
        """One iteration. ``on_wake()`` when frames arrived; ``on_sample(t)`` after a SYNC stamped ``t``
        was processed (hil.loopstats measures the loop between the two)."""
        tb = self.timebase
        if not self.started:
            self.start(tb.now())
        now = tb.now()
        deadline = now + self.SLICE
        due = self.next_deadline()
        if due is not None:
            deadline = min(deadline, max(due, now))
        self._update_filters()
        msg = tb.recv_until(deadline)
        now = tb.now()
        if on_wake is not None and msg is not None:
            on_wake()
        syncs = self.counters.syncs
        while not self._calls.empty():
            self._now = now
            self._calls.get_nowait()(self)
        if msg is not None:
            # Everything that arrived with it: the plant's shaft state and SYNC come at the same instant,
            # and the shaft must be latched before SYNC samples it (else TPDO k carries state k-1).
            batch = [msg]
            while (more := self.bus.recv(timeout=0)) is not None:
                batch.append(more)
            for frame in [m for m in batch if not self.link.offer(m)]:
                self.handle(frame, now)
        self.poll(now)
        if on_sample is not None and self.counters.syncs != syncs:
            # one sample per SYNC taken; two in one batch means the first was taken late, not missed
            sync_cob = self._sync_cob
            for m in batch:
                if m.arbitration_id == sync_cob:
                    on_sample(float(m.timestamp))

    def run(self, duration: float | None = None, on_wake: Callable[[], None] | None = None,
            on_sample: Callable[[float], None] | None = None) -> None:
        """Serve until :meth:`stop` (or ``duration`` seconds of bus time); the hooks as in :meth:`step`."""
        tb = self.timebase
        end = None if duration is None else tb.now() + duration
        while not self._stop.is_set() and (end is None or tb.now() < end):
            self.step(on_wake, on_sample)
