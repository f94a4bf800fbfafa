"""The CSA12-style servo drive's logic as a CANopen CiA 402 node, without any I/O loop.

:class:`DriveNode` is :class:`~hil.canopen.node.CanopenSlave` plus the power state machine
(:mod:`hil.servo_drive.cia402`), the alarms and the drive physics (:mod:`hil.servo_drive.amplifier`)
run once per SYNC. Frames go to a ``send`` callable; :class:`~hil.servo_drive.drive.ServoDrive` adds
the bus.

One SYNC (period T = 0x1006) is six phases in this order, after the base class applied the latched
synchronous RPDOs (controlword, D/A code, targets) and before it transmits the TPDOs:

1. sense (amplifier): the latest shaft state from the link, encoder counts, velocity, speed monitor;
2. targets (node): the speed or current target from the mode and the latched commands;
3. control (amplifier): the speed loop and the first-order current loop;
4. alarms (node): the causes found, each new alarm tripped (EMCY, fault reaction);
5. actuate (amplifier): the motor torque Kt*i to the link, the actual values;
6. status (node): the automatic transitions 12 and 14 and the statusword's dynamic bits.

The phases pass plain floats and an int of alarm bits (:data:`~hil.servo_drive.alarms.ALARM_BIT`)
and read the store's dict directly with prebuilt keys: no per-SYNC sets, enum hashing or store
method calls.
"""

from __future__ import annotations

import logging
from collections import deque
from collections.abc import Callable
from enum import IntEnum

import can

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.node import CanopenSlave, NmtState
from hil.canopen.od import Entry, Value
from hil.canopen.pdo import Direction, PdoChannel
from hil.canopen.protocol import Command, ErrorRegister, State, Statusword
from hil.joint_card.converters import CODE_MAX, CODE_MIN, LSB
from hil.servo_drive import objects as o
from hil.servo_drive.alarms import ALARM_BIT, ALARMS, BIT_COMMAND_TIMEOUT, BIT_ENCODER, Alarm, ErrorCode, TimeoutCause
from hil.servo_drive.amplifier import Amplifier
from hil.servo_drive.cia402 import TRANSITIONS, Transition, decode
from hil.servo_drive.link import InertiaLoad, ShaftLink
from hil.servo_drive.motion import HALT, MODE_BITS, MOTION_MODES, Motion
from hil.servo_drive.objects import (
    K_ANALOG_COMMAND,
    K_CONTROLWORD,
    K_ERROR_CODE,
    K_ERROR_REGISTER,
    K_MODES_DISPLAY,
    K_MODES_OF_OPERATION,
    K_POSITION_ACTUAL,
    K_QUICK_STOP_OPTION,
    K_STATUSWORD,
    K_TARGET_TORQUE,
    K_TARGET_VELOCITY,
    K_VELOCITY_WINDOW,
)
from hil.servo_drive.params import PARAM_INDICES, DriveCounters, DriveParams

log = logging.getLogger(__name__)


class AbortOption(IntEnum):
    """0x6007 abort connection option codes (CiA 402-2)."""

    NONE = 0
    FAULT = 1
    DISABLE_VOLTAGE = 2
    QUICK_STOP = 3


CLOCK_EPS = 1e-7  # s: the drive's own clock tick is due this close to its instant (bus clocks count ns)

STANDSTILL_FRACTION = 0.01  # of max speed: the fault reaction / quick stop ends below this
TORQUE_REACHED_FRACTION = 0.02  # of rated current: "target reached" in the torque modes
WARNING_FRACTION = 0.9  # of an alarm threshold: statusword bit 7
# 0x605A (CiA 402-2): 1-4 stop (on a ramp or a limit), then SWITCH ON DISABLED; 5-8 stop and stay in
# QUICK STOP ACTIVE. The drive stops on its quick stop ramp whichever ramp the code names; the EDS's
# limits (2..6) bound what a master may write.
QUICK_STOP_TO_DISABLED = range(1, 5)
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
ANALOG_CURRENT, ANALOG_SPEED, NO_MODE = o.Mode.ANALOG_CURRENT, o.Mode.ANALOG_SPEED, o.Mode.NO_MODE
CYCLIC_SYNC_VELOCITY = o.Mode.CYCLIC_SYNC_VELOCITY
CYCLIC_SYNC_TORQUE = o.Mode.CYCLIC_SYNC_TORQUE
POWERED_STATES = tuple(s for s in State if s.power_enabled)
OPERATION_ENABLED, QUICK_STOP_ACTIVE = State.OPERATION_ENABLED, State.QUICK_STOP_ACTIVE
FAULT_REACTION_ACTIVE, NOT_READY_TO_SWITCH_ON = State.FAULT_REACTION_ACTIVE, State.NOT_READY_TO_SWITCH_ON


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
        super().__init__(o.DRIVE_OD, node_id, send, {o.SERIAL_NUMBER: self.axis, **(params or {})})
        self.link = link if link is not None else InertiaLoad(self.axis, 3e-4)
        self.amplifier = Amplifier(self.link)
        self.drive_counters = DriveCounters()
        self.transitions: deque[Transition] = deque(maxlen=256)
        self._set_state(State.NOT_READY_TO_SWITCH_ON)
        self.alarms: list[Alarm] = []  # latched, in order of occurrence
        self.held: set[Alarm] = set()  # injected causes that stay until released
        self.causes: set[Alarm] = set()  # causes present at the last SYNC (detected or held)
        self._maps_command = [False] * (len(self.rpdos) + 1)  # by RPDO number: it maps a command object
        self.motion = Motion()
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
        self._set_mode(o.Mode(self.store.get_int(o.MODES_OF_OPERATION)))
        self.p = DriveParams.from_store(self.store.values)
        self._params_dirty = False
        self._set_state(State.NOT_READY_TO_SWITCH_ON)
        self.transitions.clear()
        self.transitions.append(Transition.POWER_ON)
        self.alarms.clear()
        self.causes = set(self.held)
        self.amplifier.reset()
        self.previous_controlword = 0
        self._syncs_since_command = 0
        self._last_sync: float | None = None  # the SYNC-loss timer's start (0x200A rule)
        self._sync_seen = False  # a SYNC came since the reset: it clocks the drive
        self._free_next: float | None = None  # no SYNC yet and power on: the drive's own clock ticks then
        self._halt = False
        self.motion.reset()
        self.motion.shift = 0
        self._reaction_count = 0
        self._refresh_derived()
        self._update_statusword()

    def _on_reset_application(self) -> None:
        self._init_application()

    def _refresh_derived(self) -> None:
        self.store[(o.RATED_TORQUE, 0)] = max(0, round(self.p.torque_constant * self.p.rated_current * 1000))
        self._dt = self.store.get_int(o.CYCLE_PERIOD) * 1e-6
        self._sync_loss_span = self.p.command_timeout * self._dt  # the SYNC-loss timer's length (0x200A rule)
        self.amplifier.configure(self.p, self._dt)
        self.motion.configure(self.p, self._dt)

    def _on_nmt(self, old: NmtState, new: NmtState) -> None:
        self._params_dirty = True  # a reset communication may have restored 0x1006
        if self.state is State.NOT_READY_TO_SWITCH_ON and new is not NmtState.INITIALISING:
            self._go(State.SWITCH_ON_DISABLED, Transition.SELF_TEST_DONE)
        if new is NmtState.STOPPED and old is not NmtState.STOPPED:
            self._abort_connection()  # CiA 402: NMT STOPPED is one of the 0x6007 events

    # --- object access hooks ---------------------------------------------------------------------
    def _on_write(self, entry: Entry, value: Value) -> Value:
        key = entry.key
        if key == K_CONTROLWORD:
            assert isinstance(value, int)
            self._controlword(value)
        elif key in o.COMMAND_OBJECTS:
            assert isinstance(value, int)
            if self.state is not OPERATION_ENABLED:
                if value != 0:
                    self.drive_counters.commands_ignored += 1
                    raise SdoAbort(AbortCode.DEVICE_STATE, "command before servo-on: ignored")
                return 0
            self._syncs_since_command = 0
            if key == K_ANALOG_COMMAND and not CODE_MIN <= value <= CODE_MAX:
                self.drive_counters.dac_clamped += 1
                value = min(max(value, CODE_MIN), CODE_MAX)
        elif key == K_MODES_OF_OPERATION:
            assert isinstance(value, int)
            try:
                mode = o.Mode(value)
            except ValueError:
                raise SdoAbort(AbortCode.VALUE_RANGE, f"mode {value} not supported") from None
            if mode is not self._mode:  # an RPDO4 repeating the mode changes nothing
                self.store[K_MODES_DISPLAY] = int(mode)
                self._set_mode(mode)
                self.amplifier.integral = 0.0
                self.motion.reset()
        elif entry.index == o.ALARM_CONTROL and entry.subindex in o.ALARM_WRITE_SUBS:
            assert isinstance(value, int)
            if value:
                alarm = Alarm.by_number(value)
                if entry.subindex == o.ALARM_RELEASE_SUB:
                    self.release(alarm)
                else:
                    self.inject(alarm, hold=entry.subindex == o.ALARM_HOLD_SUB)
        elif entry.index in PARAM_INDICES or entry.index == o.CYCLE_PERIOD:
            self._params_dirty = True
        return value

    def _on_read(self, entry: Entry) -> Value:
        if entry.index == o.ALARM_CONTROL:
            if entry.subindex == o.ALARM_CAUSES_SUB:
                return sum(1 << (a.number - 1) for a in self.causes)
            if entry.subindex == o.ALARM_LATCHED_SUB:
                return self.alarms[0].number if self.alarms else 0
        if entry.index == o.COUNTERS and entry.subindex:  # sub-index 0, the record's highest, is its declared const
            c, d = self.counters, self.drive_counters
            sdo = self.sdo.counters
            live = {1: d.commands_ignored, 2: c.bad_frames + sdo.malformed, 3: c.pdo_length_errors,
                    4: sdo.aborts_sent, 5: d.dac_clamped, 6: c.syncs, 7: c.internal_errors, 8: d.commands_refused}
            return live.get(entry.subindex, 0) & 0xFFFFFFFF
        return super()._on_read(entry)

    def _on_rpdo(self, pdo: PdoChannel, now: float) -> None:
        if self.state is OPERATION_ENABLED and self._maps_command[pdo.number]:
            self._syncs_since_command = 0

    def _compile_pdo(self, direction: Direction, number: int) -> None:
        super()._compile_pdo(direction, number)
        if direction is Direction.RX:  # whether the RPDO maps a command object, once per mapping
            self._maps_command[number] = any(e.key in o.COMMAND_OBJECTS for e in self.rpdos[number - 1].entries)

    # --- supervision (CiA 301 / 402) --------------------------------------------------------------
    def _on_rpdo_timeout(self, pdo: PdoChannel, now: float) -> None:
        """An RPDO's deadline (0x1400+n sub 5) passed: enabled, the drive faults (no command)."""
        if self.state is OPERATION_ENABLED:
            self._trip(Alarm.COMMAND_TIMEOUT, TimeoutCause.NO_COMMAND)

    def _on_heartbeat_timeout(self, node_id: int, now: float) -> None:
        super()._on_heartbeat_timeout(node_id, now)  # the heartbeat event: EMCY 0x8130
        self._abort_connection()

    def _on_heartbeat_resumed(self, node_id: int, now: float) -> None:
        if not self.alarms:  # a latched alarm keeps 0x1001 until the servo reset
            super()._on_heartbeat_resumed(node_id, now)

    def _abort_connection(self) -> None:
        """The 0x6007 reaction, while the power stage is on: 1 fault, 2 disable voltage, 3 quick stop."""
        if self.state is not OPERATION_ENABLED and self.state is not QUICK_STOP_ACTIVE:
            return
        option = self.store.get_int(o.ABORT_CONNECTION_OPTION)
        if option == AbortOption.FAULT:
            self._trip(Alarm.COMMAND_TIMEOUT, TimeoutCause.CONNECTION_LOST)
        elif option in (AbortOption.DISABLE_VOLTAGE, AbortOption.QUICK_STOP):
            command = Command.DISABLE_VOLTAGE if option == AbortOption.DISABLE_VOLTAGE else Command.QUICK_STOP
            target = TRANSITIONS.get((self.state, command))
            if target is not None:
                self.transitions.extend(target[1])
                self._go(target[0], None)

    # --- the state machine -----------------------------------------------------------------------
    def _controlword(self, value: int) -> None:
        previous = self.previous_controlword
        self._device_control(value)
        self._halt = bool(value & HALT)
        if self.state is OPERATION_ENABLED and self._motion_mode:
            self.motion.controlword(self._mode, value, previous, self.store.values)
            # the mode's bits as the event left them, before the next cycle: a master that reads 0x6041 by
            # SDO right after its controlword (no SYNC, no TPDO between) sees the homing start taken
            self._dynamic_bits = self._dynamic_bits & ~MODE_BITS | self.motion.bits
            self._update_statusword()

    def _device_control(self, value: int) -> None:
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
        old = self.state
        self._set_state(state)
        self._dynamic_bits = 0  # recomputed at the next SYNC
        amplifier = self.amplifier
        if old is State.OPERATION_ENABLED and state is not State.OPERATION_ENABLED:
            for key in o.COMMAND_OBJECTS:
                self.store[key] = 0
        if state is State.OPERATION_ENABLED and old is not State.OPERATION_ENABLED:
            self._syncs_since_command = 0
            amplifier.following_count = 0
            amplifier.integral = 0.0
            self.motion.reset()
            if self._last_sync is None:
                self._last_sync = self._now
        if state.power_enabled and not self._sync_seen and self._free_next is None:
            self._free_next = self._now + self._dt  # no SYNC: the drive's loops run on its own clock
        if not state.power_enabled:
            amplifier.power_off()
        if state in (State.FAULT_REACTION_ACTIVE, State.QUICK_STOP_ACTIVE):
            self._reaction_count = 0
        self._update_statusword()

    def _fault_reset(self) -> None:
        if any(a in self.causes for a in self.alarms):
            return  # the cause is still there: stay in FAULT
        self.alarms.clear()
        self.store[K_ERROR_REGISTER] = 0
        self.store[K_ERROR_CODE] = 0
        self.emcy(ErrorCode.NO_ERROR)
        self._go(State.SWITCH_ON_DISABLED, Transition.FAULT_RESET)

    def _trip(self, alarm: Alarm, detail: int) -> None:
        if alarm in self.alarms:
            return  # one EMCY per event: a latched alarm does not repeat
        self.alarms.append(alarm)
        register = self.store.get_int(o.ERROR_REGISTER) | ErrorRegister.GENERIC | alarm.value.register
        self.store[K_ERROR_REGISTER] = register
        self.store[K_ERROR_CODE] = int(alarm.code)
        log.warning("node %d: alarm %s (%s)", self.node_id, alarm.value.text, detail)  # as its display shows it
        self.emcy(alarm.code, bytes([alarm.number]) + detail.to_bytes(4, "little"))
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        reacts = self.state.power_enabled and alarm is not Alarm.ENCODER and self.p.fault_reaction_time > 0
        self._go(State.FAULT_REACTION_ACTIVE, Transition.FAULT_DETECTED)
        if not reacts:
            self._go(State.FAULT, Transition.FAULT_REACTION_DONE)

    def _set_state(self, state: State) -> None:
        self.state = state
        self._state_bits: int = state.value  # the statusword pattern, read every SYNC

    def _set_mode(self, mode: o.Mode) -> None:
        self._mode = mode
        self._mode_value = int(mode)  # 0x6061, written every SYNC
        self._motion_mode = mode in MOTION_MODES  # a mode of hil.servo_drive.motion (once per change, not per SYNC)

    def _update_statusword(self) -> None:
        word = self._state_bits
        if self.state is not NOT_READY_TO_SWITCH_ON:
            word |= SW_REMOTE
            if self.p.main_power:
                word |= SW_VOLTAGE_ENABLED
        values = self.store.values
        values[K_STATUSWORD] = word | self._dynamic_bits
        values[K_MODES_DISPLAY] = self._mode_value

    # --- timers ----------------------------------------------------------------------------------
    def _hook_deadline(self) -> float | None:
        """The SYNC-loss timer or the drive's own clock, whichever comes first. The SYNC-loss timer runs
        while operation is enabled with the 0x200A rule set, from the last SYNC (or the enable); it is
        tested here and in :meth:`_on_poll`, both once per step."""
        free = self._free_next
        last = self._last_sync
        if self.state is not OPERATION_ENABLED or not self.p.command_timeout or last is None:
            return free
        deadline = last + self._sync_loss_span
        return free if free is not None and free < deadline else deadline

    def _on_poll(self, now: float) -> None:
        last = self._last_sync
        if (self.state is OPERATION_ENABLED and self.p.command_timeout and last is not None
                and now >= last + self._sync_loss_span):
            self._trip(Alarm.COMMAND_TIMEOUT, TimeoutCause.NO_SYNC)
            if self.state is State.FAULT_REACTION_ACTIVE:  # no SYNC, no time base: no ramp
                self._go(State.FAULT, Transition.FAULT_REACTION_DONE)
            self.link.send_brake(self._dt)  # FAULT: the power stage is off
        free = self._free_next
        if free is not None and now + CLOCK_EPS >= free:
            if self._sync_seen or not self.state.power_enabled:
                self._free_next = None
            else:
                self._cycle(now)  # a master without SYNC (SDO only): the loops run on the drive's clock
                self._free_next = free + self._dt if free + self._dt > now else now + self._dt
                if not self.state.power_enabled:
                    self._free_next = None

    # --- every SYNC ------------------------------------------------------------------------------
    def _on_sync(self, now: float) -> None:
        self._last_sync = now
        self._sync_seen = True
        self._free_next = None
        self._cycle(now)

    def _cycle(self, now: float) -> None:
        """One period of the drive: at SYNC, or on its own clock while no SYNC ever came."""
        if self._params_dirty:
            self._params_dirty = False
            self.p = DriveParams.from_store(self.store.values)
            self._refresh_derived()
        values = self.store.values
        amplifier = self.amplifier
        found, velocity = amplifier.sense(values)
        state = self.state
        speed_target, current_target, found = self._targets(state, found)
        following = state is OPERATION_ENABLED and self._mode in SPEED_MODES
        found |= amplifier.control(state in POWERED_STATES, velocity, speed_target, current_target, following)
        if found or self.held or self.causes:  # else _alarms has nothing to do
            self._alarms(found)
        amplifier.actuate(self.state in POWERED_STATES, values)
        self._status(velocity)

    def _targets(self, state: State, found: int) -> tuple[float | None, float, int]:
        """(speed target rpm or None, current target A, alarm bits) from the mode and the latched commands;
        the command-timeout alarm."""
        p, values = self.p, self.store.values
        if state is OPERATION_ENABLED:
            self._syncs_since_command += 1
            if p.command_timeout and self._syncs_since_command > p.command_timeout:
                found |= BIT_COMMAND_TIMEOUT
            mode = self._mode
            if mode is ANALOG_CURRENT or mode is NO_MODE:
                return None, values[K_ANALOG_COMMAND] * LSB * p.analog_current_scale, found  # type: ignore[operator]
            if mode is CYCLIC_SYNC_TORQUE:
                return None, values[K_TARGET_TORQUE] / 1000.0 * p.rated_current, found  # type: ignore[operator]
            if mode is ANALOG_SPEED:
                return values[K_ANALOG_COMMAND] * LSB * p.analog_speed_scale, 0.0, found  # type: ignore[operator]
            if mode is CYCLIC_SYNC_VELOCITY:
                return float(values[K_TARGET_VELOCITY]), 0.0, found
            motion = self.motion
            speed, current = motion.targets(mode, values, values[K_CONTROLWORD], values[K_POSITION_ACTUAL],  # type: ignore[arg-type]
                                            self.amplifier.velocity_rpm)
            amplifier = self.amplifier
            if motion.shift != amplifier.position_shift:  # homed: 0x6064 of this SYNC already reads it
                values[K_POSITION_ACTUAL] = values[K_POSITION_ACTUAL] + motion.shift - amplifier.position_shift  # type: ignore[operator]
                amplifier.position_shift = motion.shift
            return speed, current, found
        if state is QUICK_STOP_ACTIVE or state is FAULT_REACTION_ACTIVE:
            return 0.0, 0.0, found
        return None, 0.0, found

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
            self.amplifier.current = 0.0

    def _status(self, velocity: float) -> None:
        """Transitions 14 (fault reaction done) and 12 (quick stop done, option 2); the statusword's
        dynamic bits (internal limit, warning, target reached, follows command)."""
        p, values, amplifier = self.p, self.store.values, self.amplifier
        speed = abs(velocity)
        standstill = speed <= STANDSTILL_FRACTION * p.max_speed
        state = self.state
        if state is FAULT_REACTION_ACTIVE:
            self._reaction_count += 1
            if standstill or self._reaction_count >= p.fault_reaction_time:
                self._go(State.FAULT, Transition.FAULT_REACTION_DONE)
        elif state is QUICK_STOP_ACTIVE and standstill and values[K_QUICK_STOP_OPTION] in QUICK_STOP_TO_DISABLED:
            self._go(State.SWITCH_ON_DISABLED, Transition.QUICK_STOP_DISABLE)
        state = self.state
        current = amplifier.current
        bits = SW_INTERNAL_LIMIT if amplifier.limited else 0
        if (speed > WARNING_FRACTION * p.overspeed_threshold
                or abs(current) > WARNING_FRACTION * p.overcurrent_threshold or not p.main_power):
            bits |= SW_WARNING
        if state is OPERATION_ENABLED:
            mode = self._mode
            if self._motion_mode:
                bits |= self.motion.bits  # bits 10, 12, 13 as the mode defines them
            else:
                if mode in SPEED_MODES:
                    reached = abs(amplifier.speed_command - velocity) <= values[K_VELOCITY_WINDOW]  # type: ignore[operator]
                else:
                    reached = (abs(amplifier.current_command - current)
                               <= TORQUE_REACHED_FRACTION * (p.rated_current or 1.0))
                if reached:
                    bits |= SW_TARGET_REACHED
                if mode in CYCLIC_MODES:
                    bits |= SW_FOLLOWS_COMMAND
        elif state is QUICK_STOP_ACTIVE and standstill:
            bits |= SW_TARGET_REACHED
        self._dynamic_bits = bits
        self._update_statusword()


_IDLE = frozenset(
    # commands that keep the state by design (not counted as refused)
    {(State.SWITCH_ON_DISABLED, Command.DISABLE_VOLTAGE), (State.SWITCH_ON_DISABLED, Command.QUICK_STOP),
     (State.READY_TO_SWITCH_ON, Command.SHUTDOWN), (State.SWITCHED_ON, Command.SWITCH_ON),
     (State.OPERATION_ENABLED, Command.ENABLE_OPERATION), (State.QUICK_STOP_ACTIVE, Command.QUICK_STOP),
     (State.FAULT, Command.DISABLE_VOLTAGE), (State.FAULT, Command.QUICK_STOP),
     (State.FAULT, Command.SHUTDOWN), (State.FAULT, Command.SWITCH_ON), (State.FAULT, Command.ENABLE_OPERATION)}
)

