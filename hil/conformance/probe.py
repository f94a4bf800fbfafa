"""A drive under test as the checks see it: NMT, SDO and the CiA 402 handshake over the bus only.

:class:`DriveProbe` wraps a :class:`~hil.conformance.tester.Tester` for one node id: reset and boot-up,
the cyclic master (the RPDOs with the controlword and the D/A code, then SYNC, as the joint card
sends them), and "the statusword of the TPDO after the n-th SYNC from now". Frames are encoded and
decoded with the node's DBC (:class:`~hil.conformance.layouts.Layouts`), so every PDO a check sends or
reads also goes through the declared layout; which PDO carries what is found by signal name
(:attr:`DriveProbe.status_kind` is the TPDO with the statusword, ...), never assumed by number.
"""

from __future__ import annotations

import contextlib
import time
from typing import Any

import can

from hil.canopen.pdo import RPDO_COMM
from hil.canopen.protocol import POWER_UP, Command, CommObject, NmtCommand, NmtState, State, cob_id, state_of
from hil.conformance.declaration import Object
from hil.conformance.layouts import Layouts
from hil.conformance.tester import (
    HEARTBEAT_BASE,
    SYNC_ID,
    CheckTimeout,
    CyclicMaster,
    SdoAborted,
    Tester,
    limit,
    time_scale,
)

# the NMT commands and heartbeat states, as the checks' byte tables name them
NMT_START, NMT_STOP = int(NmtCommand.START), int(NmtCommand.STOP)
NMT_PRE_OPERATIONAL = int(NmtCommand.ENTER_PRE_OPERATIONAL)
NMT_RESET_NODE, NMT_RESET_COMMUNICATION = int(NmtCommand.RESET_NODE), int(NmtCommand.RESET_COMMUNICATION)
HB_OPERATIONAL, HB_STOPPED = int(NmtState.OPERATIONAL), int(NmtState.STOPPED)
HB_PRE_OPERATIONAL, HB_BOOT_UP = int(NmtState.PRE_OPERATIONAL), int(NmtState.INITIALISING)

CYCLE_PERIOD = int(CommObject.CYCLE_PERIOD)
HEARTBEAT_TIME = int(CommObject.HEARTBEAT_TIME)
QUICK_STOP_OPTION = int(Object.QUICK_STOP_OPTION)
ERROR_CODE = int(Object.ERROR_CODE)

# controlwords of the CiA 402 device control commands (the protocol's table)
CW_DISABLE_VOLTAGE = Command.DISABLE_VOLTAGE.controlword
CW_QUICK_STOP = Command.QUICK_STOP.controlword
CW_SHUTDOWN = Command.SHUTDOWN.controlword
CW_SWITCH_ON = Command.SWITCH_ON.controlword  # also "disable operation" from OPERATION ENABLED
CW_ENABLE = Command.ENABLE_OPERATION.controlword
CW_FAULT_RESET = Command.FAULT_RESET.controlword

# from SWITCH ON DISABLED to each state: the controlwords, in order, and the state each one gives
# How late the suite's RPDOs may come before a drive's deadline (0x1400+n:5) trips: the suite's master
# is a thread on a shared host, not a card's timer. At least this many of its periods, and at least
# this long: a CI guest has stalled it for more than the default 50 ms (EMCY set-up, 2026-12-18).
DEADLINE_PERIODS = 50
DEADLINE_FLOOR = 0.25  # s

_POWER_UP = tuple((command.controlword, state) for command, state in POWER_UP)
PATHS: dict[State, tuple[tuple[int, State], ...]] = {
    State.SWITCH_ON_DISABLED: (),
    **{state: _POWER_UP[: n + 1] for n, (_, state) in enumerate(POWER_UP)},
    State.QUICK_STOP_ACTIVE: (*_POWER_UP, (CW_QUICK_STOP, State.QUICK_STOP_ACTIVE)),
}


class DriveProbe:
    """One drive node, seen from the bus (see the module docstring)."""

    def __init__(self, tester: Tester, node: int, layouts: Layouts, period: float) -> None:
        self.tester = tester
        self.node = node
        self.layouts = layouts
        # The SYNC period the suite sends: longer on a slow machine, but at most 5 times, so the drive's
        # SYNC-loss timer (0x200A periods of 0x1006) keeps a wide margin. 0x1006 itself stays ``period``:
        # it is also the drive's time step, and its speed loop needs a short one.
        self.period = period * min(time_scale(), 5.0)
        self.cycle_period_us = round(period * 1e6)
        self.master = CyclicMaster(tester, self.period)
        self.controlword = CW_DISABLE_VOLTAGE
        self.code = 0
        self._heartbeat: float | None = None
        # which PDO carries what, from the layouts
        self.status_kind = layouts.kind(node, "Statusword", "TPDO")
        self.feedback_kind = layouts.kind(node, "Speed_Monitor_Voltage", "TPDO")
        self.position_kind = layouts.kind(node, "Position_Actual_Value", "TPDO")
        self.torque_kind = layouts.kind(node, "Torque_Actual_Value", "TPDO")
        self.control_kind = layouts.kind(node, "Controlword", "RPDO")
        self.command_kind = layouts.kind(node, "Analog_Command_Code", "RPDO")

    # --- NMT -------------------------------------------------------------------------------------
    def reset(self) -> can.Message:
        """NMT reset node; the boot-up frame (CheckTimeout when none comes)."""
        start = self.tester.mark()
        self.tester.nmt(NMT_RESET_NODE, self.node)
        _, boot = self.tester.wait_for(  # the first 00 frame: a heartbeat may leave before the reset
            lambda m: self.tester.is_heartbeat(self.node)(m) and bytes(m.data) == b"\x00", limit(3.0), start,
            f"boot-up of node {self.node} after NMT reset node")
        self._heartbeat = None
        return boot

    def heartbeat_time(self, read: bool = False) -> float:
        """0x1017 in seconds: as read after the last reset (a STOPPED node answers no SDO), or now."""
        if read or self._heartbeat is None:
            self._heartbeat = self.tester.read_int(self.node, HEARTBEAT_TIME) / 1000.0
        return self._heartbeat

    def next_heartbeat_state(self, since: int, timeout: float | None = None) -> tuple[int, int]:
        wait = limit(3 * self.heartbeat_time() + 0.5) if timeout is None else timeout
        position, msg = self.tester.wait_for(self.tester.is_heartbeat(self.node), wait, since,
                                             f"heartbeat of node {self.node}")
        return position, (msg.data[0] if msg.data else -1)

    # --- PDO layouts -----------------------------------------------------------------------------
    def cob(self, kind: str) -> int:
        return int(self.layouts.message(self.node, kind).frame_id)

    def encode(self, kind: str, **signals: int) -> bytes:
        """The frame's bytes for raw signal values (a D/A code, not volts: the DBC may scale it)."""
        message = self.layouts.message(self.node, kind)
        values: dict[str, Any] = {s.name: 0 for s in message.signals}
        values.update(signals)
        return bytes(message.encode(values, scaling=False, strict=True))

    def decode(self, kind: str, msg: can.Message) -> dict[str, Any]:
        message = self.layouts.message(self.node, kind)
        if len(msg.data) != message.length:
            raise AssertionError(f"{message.name}: {len(msg.data)} bytes, the DBC declares {message.length}: "
                                 f"{bytes(msg.data).hex()}")
        decoded = message.decode(bytes(msg.data), decode_choices=False, scaling=False)  # raw values
        assert isinstance(decoded, dict)
        return decoded

    # --- the cyclic master (the card's part) -------------------------------------------------------
    def command(self, controlword: int, code: int | None = None) -> int:
        """From the next cycle on the RPDOs carry ``controlword`` (and the D/A ``code``); the log mark.

        Both go every cycle, the controlword too: its RPDO is event-driven (applied on receipt), and
        sending an unchanged controlword again changes nothing in CiA 402."""
        self.controlword = controlword
        if code is not None:
            self.code = code
        mark = self.tester.mark()
        if self.control_kind == self.command_kind:
            self.master.set_rpdo(self.cob(self.control_kind), self.encode(
                self.control_kind, Controlword=controlword, Analog_Command_Code=self.code))
        else:
            self.master.set_rpdo(self.cob(self.control_kind), self.encode(self.control_kind, Controlword=controlword))
            self.master.set_rpdo(self.cob(self.command_kind), self.encode(self.command_kind,
                                                                          Analog_Command_Code=self.code))
        return mark

    def silence(self) -> int:
        """Stop sending the RPDOs (SYNC goes on); the log mark."""
        mark = self.tester.mark()
        self.master.set_rpdo(self.cob(self.control_kind), None)
        self.master.set_rpdo(self.cob(self.command_kind), None)
        return mark

    def start_master(self) -> None:
        """0x1006 = the nominal period, NMT start, then the RPDOs + SYNC every (scaled) period."""
        self.tester.write_int(self.node, CYCLE_PERIOD, 0, self.cycle_period_us, 4)
        self.command(CW_DISABLE_VOLTAGE, 0)
        self.tester.nmt(NMT_START, self.node)
        self.master.start()

    def widen_rpdo_deadlines(self) -> None:
        """Each monitored RPDO deadline (0x1400..0x1403 sub 5, where set) to at least DEADLINE_PERIODS
        periods and DEADLINE_FLOOR: a timeout then means the RPDOs stopped, not that the suite stalled."""
        wanted = min(round(max(DEADLINE_PERIODS * self.period, DEADLINE_FLOOR) * 1000), 0xFFFF)
        for comm in range(RPDO_COMM, RPDO_COMM + 4):
            with contextlib.suppress(SdoAborted):  # no such PDO or sub-index: nothing monitored there
                current = self.tester.read_int(self.node, comm, 5)
                if 0 < current < wanted:
                    self.tester.write_int(self.node, comm, 5, wanted, 2)

    def stop_master(self) -> None:
        self.master.stop()
        if self.master.error is not None:
            raise AssertionError(f"the cyclic master failed: {self.master.error}")

    def tpdo_after(self, kind: str, since: int, syncs: int = 2) -> tuple[int, can.Message]:
        """The ``kind`` TPDO that follows the ``syncs``-th SYNC after ``since``."""
        position = since
        for _ in range(syncs):
            position, _ = self.tester.wait_for(self.tester.is_id(SYNC_ID), limit(1.0) + 5 * self.period, position,
                                               "the master's SYNC")
            position += 1
        cob = self.cob(kind)
        return self.tester.wait_for(self.tester.is_id(cob), limit(1.0) + 2 * self.period, position,
                                    f"{kind} (0x{cob:03X}) of node {self.node} after SYNC")

    def statusword(self, since: int, syncs: int = 2) -> int:
        _, msg = self.tpdo_after(self.status_kind, since, syncs)
        return int(self.decode(self.status_kind, msg)["Statusword"])

    def state(self, since: int, syncs: int = 2) -> State | None:
        return state_of(self.statusword(since, syncs))

    def _tpdo1_states(self, since: int, until: int | None = None) -> list[tuple[State | None, int]]:
        cob = self.cob(self.status_kind)
        frames = self.tester.frames(since, self.tester.is_id(cob), until)
        words = [int(self.decode(self.status_kind, m)["Statusword"]) for m in frames]
        return [(state_of(w), w) for w in words]

    def apply(self, controlword: int, expect: State, code: int | None = None) -> tuple[State | None, int]:
        """Send ``controlword`` until a TPDO1 shows ``expect`` (then it must show it once more).

        Returns the state and statusword shown: ``expect``, or at the time limit the last one seen.
        The TPDO1 of a SYNC can arrive after the next SYNC on a loaded machine, so the state is
        awaited (at most ``limit(1 s)`` + 20 periods) rather than read at a fixed SYNC.
        """
        mark = self.command(controlword, code)
        cob = self.cob(self.status_kind)
        timeout = limit(1.0) + 20 * self.period
        try:
            position, _ = self.wait_state(expect, mark, timeout)
        except CheckTimeout:
            seen = self._tpdo1_states(mark)
            return seen[-1] if seen else (None, -1)
        _, msg = self.tester.wait_for(self.tester.is_id(cob), timeout, position + 1, self.status_kind)
        word = int(self.decode(self.status_kind, msg)["Statusword"])
        return state_of(word), word

    def hold(self, controlword: int, stays: State, syncs: int = 4) -> tuple[State | None, int]:
        """Send ``controlword`` for ``syncs`` SYNCs (and two TPDO1 more, for a late drive): every
        TPDO1 meanwhile must show ``stays``. Returns ``stays`` or the first other state shown."""
        mark = self.command(controlword)
        position = mark
        for _ in range(syncs):
            position, _ = self.tester.wait_for(self.tester.is_id(SYNC_ID), limit(1.0) + 5 * self.period, position,
                                               "the master's SYNC")
            position += 1
        cob = self.cob(self.status_kind)
        for _ in range(2):
            position, _ = self.tester.wait_for(self.tester.is_id(cob), limit(1.0) + 5 * self.period, position,
                                               self.status_kind)
            position += 1
        seen = self._tpdo1_states(mark, position)
        for state, word in seen:
            if state is not stays:
                return state, word
        return seen[-1]

    def wait_state(self, wanted: State, since: int, timeout: float) -> tuple[int, list[State | None]]:
        """Wait until a TPDO1 after ``since`` shows ``wanted``; its position and the states seen before."""
        seen: list[State | None] = []
        position = since
        cob = self.cob(self.status_kind)
        deadline = time.monotonic() + timeout  # for all of it: TPDOs of another state keep coming every SYNC
        while True:
            try:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CheckTimeout(wanted.label)
                position, msg = self.tester.wait_for(self.tester.is_id(cob), left, position, self.status_kind)
            except CheckTimeout:
                raise CheckTimeout(f"node {self.node}: {wanted.label} not reached within {timeout:.1f} s; "
                                   f"states seen: {[s.label if s else None for s in seen[-8:]]}") from None
            state = state_of(int(self.decode(self.status_kind, msg)["Statusword"]))
            if state is wanted:
                return position, seen
            if not seen or seen[-1] is not state:
                seen.append(state)
            position += 1

    def to_switch_on_disabled(self) -> None:
        """From any state to SWITCH ON DISABLED (a fault reset edge first if faulted)."""
        state, word = self.apply(CW_DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED)
        if state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.wait_state(State.FAULT, self.command(CW_DISABLE_VOLTAGE), limit(5.0))
            state, word = self.apply(CW_FAULT_RESET, State.SWITCH_ON_DISABLED)
            self.apply(CW_DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED)
        if state is not State.SWITCH_ON_DISABLED:
            raise AssertionError(f"node {self.node}: cannot reach SWITCH ON DISABLED (statusword 0x{word:04X})")

    def go(self, target: State) -> None:
        """SWITCH ON DISABLED, then the path to ``target``; each step checked."""
        self.to_switch_on_disabled()
        for cw, state in PATHS[target]:
            reached, word = self.apply(cw, state)
            if reached is not state:
                raise AssertionError(f"node {self.node}: setting up {target.label}: controlword 0x{cw:04X} gave "
                                     f"statusword 0x{word:04X}{self._error_text()}, expected {state.label}")

    def _error_text(self) -> str:
        """The drive's error code (0x603F), for a message: why it faulted."""
        try:
            return f" (error code 0x{self.tester.read_int(self.node, ERROR_CODE):04X})"
        except (SdoAborted, CheckTimeout):
            return ""

    def heartbeat_id(self) -> int:
        return cob_id(HEARTBEAT_BASE, self.node)
