"""CiA 402 power drive state machine and the CSA12 steps of seed 000 §4.2, as byte tables:
controlword in (its RPDO, encoded with the DBC), statusword out (its TPDO, on change).

The suite is the master here, as the joint card is: every period the RPDOs then SYNC
(:class:`~hil.conformance.tester.CyclicMaster`), with 0x1006 set to that period.
"""

from __future__ import annotations

import contextlib
import itertools
from collections.abc import Iterator

import can
import pytest

from hil.canopen.protocol import State, Statusword, state_of
from hil.conformance.clauses import Clause, clause
from hil.conformance.probe import (
    CW_DISABLE_VOLTAGE,
    CW_ENABLE,
    CW_FAULT_RESET,
    CW_QUICK_STOP,
    CW_SHUTDOWN,
    CW_SWITCH_ON,
    QUICK_STOP_OPTION,
    DriveProbe,
)
from hil.conformance.tester import EMCY_BASE, SdoAborted, limit

pytestmark = pytest.mark.hil_profile("drive")
ANALOG_COMMAND = 0x2100  # the CSA12 D/A code (docs/drive.md)

S = State
# (transition, from state, controlword in, state out)
TRANSITIONS: list[tuple[str, State, int, State]] = [
    ("2", S.SWITCH_ON_DISABLED, CW_SHUTDOWN, S.READY_TO_SWITCH_ON),
    ("3", S.READY_TO_SWITCH_ON, CW_SWITCH_ON, S.SWITCHED_ON),
    ("3+4", S.READY_TO_SWITCH_ON, CW_ENABLE, S.OPERATION_ENABLED),
    ("4", S.SWITCHED_ON, CW_ENABLE, S.OPERATION_ENABLED),
    ("5", S.OPERATION_ENABLED, CW_SWITCH_ON, S.SWITCHED_ON),
    ("6", S.SWITCHED_ON, CW_SHUTDOWN, S.READY_TO_SWITCH_ON),
    ("7", S.READY_TO_SWITCH_ON, CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    ("7-quick-stop", S.READY_TO_SWITCH_ON, CW_QUICK_STOP, S.SWITCH_ON_DISABLED),
    ("8", S.OPERATION_ENABLED, CW_SHUTDOWN, S.READY_TO_SWITCH_ON),
    ("9", S.OPERATION_ENABLED, CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    ("10", S.SWITCHED_ON, CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    ("10-quick-stop", S.SWITCHED_ON, CW_QUICK_STOP, S.SWITCH_ON_DISABLED),
    ("11", S.OPERATION_ENABLED, CW_QUICK_STOP, S.QUICK_STOP_ACTIVE),
    ("12", S.QUICK_STOP_ACTIVE, CW_DISABLE_VOLTAGE, S.SWITCH_ON_DISABLED),
    ("16", S.QUICK_STOP_ACTIVE, CW_ENABLE, S.OPERATION_ENABLED),
]
del S


@pytest.fixture(scope="module")
def mastered(drive: DriveProbe) -> Iterator[DriveProbe]:
    """The drive in OPERATIONAL with the suite as its cyclic master; quick stop option 6 (stay in QUICK
    STOP ACTIVE), so transitions 12 and 16 can be taken. An RPDO deadline the drive monitors
    (0x1400+n:5, CiA 301) is widened first, in PRE-OPERATIONAL (:meth:`DriveProbe.widen_rpdo_deadlines`)."""
    drive.widen_rpdo_deadlines()
    drive.start_master()
    try:
        with contextlib.suppress(SdoAborted):  # if refused, the transition 12 / 16 checks show what it does
            drive.tester.write_int(drive.node, QUICK_STOP_OPTION, 0, 6, 2)
        yield drive
    finally:
        drive.stop_master()


def servo_off(drive: DriveProbe) -> None:
    drive.command(CW_DISABLE_VOLTAGE, 0)


def small_code() -> int:
    """A D/A code that turns the motor a little: about 15 mA, 20 rpm after 8 periods of 10 ms, below
    the standstill speed, so a quick stop ends at once."""
    return 4


def stop_motor(drive: DriveProbe) -> None:
    """Quick stop (the drive brakes to standstill: statusword bit 10), then disable voltage."""
    state, _ = drive.apply(CW_QUICK_STOP, State.QUICK_STOP_ACTIVE, code=0)
    if state is State.QUICK_STOP_ACTIVE:
        cob = drive.cob(drive.status_kind)

        def standstill(m: can.Message) -> bool:
            reached = Statusword.TARGET_REACHED
            return m.arbitration_id == cob and bool(drive.decode(drive.status_kind, m)["Statusword"] & reached)

        drive.tester.wait_for(standstill, limit(2.0) + 100 * drive.period, drive.tester.mark(),
                              "standstill after quick stop")
    servo_off(drive)


@clause(Clause.DS402_BOOT)
def test_reset_reaches_switch_on_disabled(drive: DriveProbe) -> None:
    """after NMT reset node: SWITCH ON DISABLED without a command (transitions 0 and 1)"""
    drive.reset()
    word = drive.tester.read_int(drive.node, 0x6041)
    assert state_of(word) is State.SWITCH_ON_DISABLED, f"statusword 0x{word:04X} after reset node"


@pytest.mark.parametrize(("number", "source", "controlword", "target"), TRANSITIONS,
                         ids=[f"transition-{t[0]}" for t in TRANSITIONS])
@clause(Clause.DS402_TRANSITION)
def test_transition(mastered: DriveProbe, number: str, source: State, controlword: int, target: State) -> None:
    """CiA 402 transition: controlword in, statusword state out"""
    drive = mastered
    drive.go(source)
    state, word = drive.apply(controlword, target)
    assert state is target, (f"transition {number}: {source.label} + controlword 0x{controlword:04X} -> "
                             f"statusword 0x{word:04X} ({state.label if state else '?'}), expected {target.label}")


@clause(Clause.SEED_SERVO_ON)
def test_servo_on_and_off(mastered: DriveProbe) -> None:
    """servo on = 0x0006, 0x000F (switch on + enable); servo off = 0x0007 (disable operation)"""
    drive = mastered
    drive.go(State.SWITCH_ON_DISABLED)
    table = [(CW_SHUTDOWN, State.READY_TO_SWITCH_ON), (CW_ENABLE, State.OPERATION_ENABLED),
             (CW_SWITCH_ON, State.SWITCHED_ON), (CW_ENABLE, State.OPERATION_ENABLED),
             (CW_SWITCH_ON, State.SWITCHED_ON), (CW_SHUTDOWN, State.READY_TO_SWITCH_ON)]
    for cw, expected in table:
        state, word = drive.apply(cw, expected)
        assert state is expected, f"controlword 0x{cw:04X}: statusword 0x{word:04X}, expected {expected.label}"


@clause(Clause.DS402_BIT7_HELD)
def test_bit7_held_decodes_nothing(mastered: DriveProbe) -> None:
    """while bit 7 stays set a shutdown (0x0086) is not decoded; 0x0006 then is"""
    drive = mastered
    drive.go(State.SWITCH_ON_DISABLED)
    for cw in (CW_FAULT_RESET, CW_FAULT_RESET | CW_SHUTDOWN, CW_FAULT_RESET | CW_SHUTDOWN):
        state, word = drive.hold(cw, State.SWITCH_ON_DISABLED, syncs=2)
        assert state is State.SWITCH_ON_DISABLED, f"controlword 0x{cw:04X} with bit 7 held: statusword 0x{word:04X}"
    state, word = drive.apply(CW_SHUTDOWN, State.READY_TO_SWITCH_ON)
    assert state is State.READY_TO_SWITCH_ON, f"0x0006 after bit 7 fell: statusword 0x{word:04X}"


def command_timeout_fault(drive: DriveProbe, controlword: int) -> None:
    """OPERATION ENABLED with ``controlword``, then the RPDOs stop (SYNC goes on) until FAULT."""
    drive.go(State.OPERATION_ENABLED)
    state, word = drive.apply(controlword, State.OPERATION_ENABLED)
    assert state is State.OPERATION_ENABLED, f"0x{controlword:04X} in OPERATION ENABLED: statusword 0x{word:04X}"
    mark = drive.silence()
    _, seen = drive.wait_state(State.FAULT, mark, limit(5.0) + 200 * drive.period)
    odd = [s for s in seen if s not in (State.OPERATION_ENABLED, State.FAULT_REACTION_ACTIVE)]
    assert not odd, f"on the way to FAULT: {[s.label if s else None for s in seen]}"


@clause(Clause.DS402_FAULT_RESET_EDGE)
def test_fault_reset_needs_the_rising_edge(mastered: DriveProbe) -> None:
    """FAULT with bit 7 already high: the held level does not reset; the next rising edge does, once"""
    drive = mastered
    held = CW_ENABLE | CW_FAULT_RESET  # 0x008F: rising edge in OPERATION ENABLED: no effect there
    command_timeout_fault(drive, held)
    for _ in range(2):
        state, word = drive.hold(held, State.FAULT)
        assert state is State.FAULT, (
            f"bit 7 held high since before the fault: statusword 0x{word:04X} ({state.label if state else '?'}); "
            "a fault reset needs the rising edge, the level must not count")
    state, word = drive.hold(CW_ENABLE, State.FAULT, syncs=2)  # bit 7 falls; enable operation is not a command in FAULT
    assert state is State.FAULT, f"0x000F in FAULT: statusword 0x{word:04X}"
    mark = drive.tester.mark()
    state, word = drive.apply(held, State.SWITCH_ON_DISABLED)  # the rising edge
    assert state is State.SWITCH_ON_DISABLED, f"rising edge of bit 7 in FAULT: statusword 0x{word:04X}"
    for _ in range(2):
        state, word = drive.hold(held, State.SWITCH_ON_DISABLED)
        assert state is State.SWITCH_ON_DISABLED, f"bit 7 held after the reset: statusword 0x{word:04X}"
    emcy = EMCY_BASE + drive.node
    resets = drive.tester.frames(mark, lambda m: m.arbitration_id == emcy and bytes(m.data[:2]) == b"\0\0")
    assert len(resets) == 1, f"{len(resets)} error-reset EMCYs for one rising edge"
    servo_off(drive)


@clause(Clause.COMMAND_TIMEOUT)
def test_command_timeout_faults_and_reset_clears(mastered: DriveProbe) -> None:
    """no command while enabled: FAULT (13, 14); not before 3 SYNCs; servo reset (15) clears it"""
    drive = mastered
    drive.go(State.OPERATION_ENABLED)
    mark = drive.silence()
    for _ in range(3):
        _, msg = drive.tpdo_after(drive.status_kind, mark, syncs=1)
        word = int(drive.decode(drive.status_kind, msg)["Statusword"])
        assert state_of(word) is State.OPERATION_ENABLED, f"FAULT within 3 SYNCs of the last command (0x{word:04X})"
    drive.wait_state(State.FAULT, mark, limit(5.0) + 200 * drive.period)
    state, word = drive.hold(CW_DISABLE_VOLTAGE, State.FAULT, syncs=2)
    assert state is State.FAULT, f"0x0000 in FAULT: statusword 0x{word:04X}"
    state, word = drive.apply(CW_FAULT_RESET, State.SWITCH_ON_DISABLED)
    assert state is State.SWITCH_ON_DISABLED, f"servo reset (0x0000 -> 0x0080): statusword 0x{word:04X}"
    assert drive.tester.read_int(drive.node, 0x603F) == 0, "0x603F error code not cleared by the reset"
    state, word = drive.apply(CW_SHUTDOWN, State.READY_TO_SWITCH_ON)
    assert state is State.READY_TO_SWITCH_ON, f"after the reset 0x0006: statusword 0x{word:04X}"
    servo_off(drive)


@clause(Clause.SEED_COMMAND_IGNORED)
def test_command_before_servo_on_is_ignored(mastered: DriveProbe) -> None:
    """a D/A current command (its RPDO, SDO 0x2100) in SWITCHED ON: no torque, not kept; enabled: applied"""
    drive = mastered
    drive.go(State.SWITCHED_ON)
    mark = drive.command(CW_SWITCH_ON, 300)
    for syncs in (2, 3, 4):
        _, msg = drive.tpdo_after(drive.torque_kind, mark, syncs)
        torque = drive.decode(drive.torque_kind, msg)["Torque_Actual_Value"]
        assert torque == 0, f"D/A code 300 before servo-on: torque actual {torque} per mille"
    with contextlib.suppress(SdoAborted):  # by SDO too: refused (0x08000022) or taken, but not kept
        drive.tester.write_int(drive.node, ANALOG_COMMAND, 0, 300, 2)
    kept = drive.tester.read_int(drive.node, ANALOG_COMMAND, signed=True)
    assert kept == 0, f"0x2100 written 300 by SDO in SWITCHED ON reads {kept}: the command was kept"
    mark = drive.command(CW_ENABLE, 0)
    for syncs in (2, 3):
        _, msg = drive.tpdo_after(drive.torque_kind, mark, syncs)
        torque = drive.decode(drive.torque_kind, msg)["Torque_Actual_Value"]
        assert torque == 0, f"servo on with code 0 after an ignored command: torque actual {torque}"
    code = small_code()
    mark = drive.command(CW_ENABLE, code)
    torques = []
    for syncs in range(2, 8):  # a late drive's TPDO2 may still be from before the command
        _, msg = drive.tpdo_after(drive.torque_kind, mark, syncs)
        torques.append(drive.decode(drive.torque_kind, msg)["Torque_Actual_Value"])
        if torques[-1] > 0:
            break
    stop_motor(drive)
    assert torques[-1] > 0, f"D/A code +{code} while enabled: torque actual {torques}, expected > 0"


@clause(Clause.SEED_FEEDBACK)
def test_position_and_speed_every_sync(mastered: DriveProbe) -> None:
    """enabled with a current command: position and speed change in the TPDO of every SYNC"""
    drive = mastered
    drive.go(State.OPERATION_ENABLED)
    mark = drive.command(CW_ENABLE, small_code())
    positions: list[int] = []
    speeds: list[int] = []
    kind = drive.feedback_kind  # the per-SYNC TPDO: its position (absolute, or the 16-bit counter) and speed
    signals = [sig.name for sig in drive.layouts.message(drive.node, kind).signals]
    counter = "Position_Actual_Value" not in signals
    for syncs in range(3, 9):
        _, t1 = drive.tpdo_after(kind, mark, syncs)
        values = drive.decode(kind, t1)
        if counter:
            count = int(values["Encoder_Counter"])
            previous = positions[-1] if positions else count
            positions.append(previous + (count - previous % 65536 + 32768) % 65536 - 32768)  # unwrapped
        else:
            positions.append(int(values["Position_Actual_Value"]))
        speeds.append(int(values["Speed_Monitor_Voltage"]))
    _, t2 = drive.tpdo_after(drive.torque_kind, mark, 9)
    torque = int(drive.decode(drive.torque_kind, t2)["Torque_Actual_Value"])
    stop_motor(drive)
    if torque > 0 and set(positions) == {positions[0]} and not any(speeds):
        pytest.skip("torque but no shaft motion: the drive has no mechanics attached "
                    "(hil drive --mech inertia, or hil plant); position and speed feedback not checkable")
    assert all(b >= a for a, b in itertools.pairwise(positions)) and positions[-1] > positions[0], (
        f"position actual under a positive current command: {positions}")
    assert speeds[-1] > speeds[0], f"speed monitor under a positive current command: {speeds}"
