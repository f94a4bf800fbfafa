"""CiA 402 power state machine: every transition 0-16 as a byte table (controlword in, statusword out).

Controlwords are written and statuswords read by SDO on the wire (0x601/0x581); the statusword
includes bit 4 (voltage enabled: main power present) and bit 9 (remote), and no dynamic bits
because no SYNC runs between the writes (except for transition 14, which needs one).
"""

from __future__ import annotations

import pytest
from drive_support import Wire

from hil.canopen.errors import AbortCode
from hil.servo_drive.alarms import Alarm
from hil.servo_drive.cia402 import Command, State, Transition, decode, state_of

SOD, RTSO, SO, OE, QSA, FRA, FAULT = 0x0250, 0x0231, 0x0233, 0x0237, 0x0217, 0x021F, 0x0218
TO_START = {
    "SOD": [],
    "RTSO": [0x06],
    "SO": [0x06, 0x07],
    "OE": [0x06, 0x07, 0x0F],
    "QSA": [0x06, 0x07, 0x0F, 0x02],
}

# (transition, start state, controlword, statusword after)
TABLE = [
    (2, "SOD", 0x0006, RTSO),
    (3, "RTSO", 0x0007, SO),
    ((3, 4), "RTSO", 0x000F, OE),  # switch on + enable operation
    (4, "SO", 0x000F, OE),
    (5, "OE", 0x0007, SO),
    (6, "SO", 0x0006, RTSO),
    (7, "RTSO", 0x0000, SOD),
    (7, "RTSO", 0x0002, SOD),  # quick stop from READY TO SWITCH ON
    (8, "OE", 0x0006, RTSO),
    (9, "OE", 0x0000, SOD),
    (10, "SO", 0x0000, SOD),
    (10, "SO", 0x0002, SOD),
    (11, "OE", 0x0002, QSA),
    (12, "QSA", 0x0000, SOD),
    (16, "QSA", 0x000F, OE),
    # don't-care bits do not matter (bit 8 halt, bits 4-6 and 9-15 mode-specific/manufacturer)
    (2, "SOD", 0xFF76 & ~0x0080 & ~0x0001 & ~0x0008, RTSO),
]

# (start state, controlword): illegal here, the state stays
ILLEGAL = [
    ("SOD", 0x0007), ("SOD", 0x000F), ("SOD", 0x0080), ("RTSO", 0x0080), ("SO", 0x0080),
    ("OE", 0x0080), ("QSA", 0x0006), ("QSA", 0x0007), ("QSA", 0x0080),
]
STATUS = {"SOD": SOD, "RTSO": RTSO, "SO": SO, "OE": OE, "QSA": QSA}


def reach(wire: Wire, start: str) -> None:
    for cw in TO_START[start]:
        wire.controlword(cw)
    assert wire.statusword() == STATUS[start]


def to_fault(wire: Wire) -> None:
    reach(wire, "OE")
    assert wire.write(0x2110, 1, bytes([Alarm.OVER_CURRENT.number]))[0] == 0x60
    assert wire.statusword() == FRA  # 13: fault reaction active
    wire.sync()
    assert wire.statusword() == FAULT  # 14: at standstill the reaction is done


def test_transitions_0_and_1_at_boot(wire: Wire) -> None:
    assert [(m.arbitration_id, bytes(m.data)) for m in wire.sent[:1]] == [(0x701, b"\x00")]  # boot-up
    assert list(wire.node.transitions)[:2] == [Transition.POWER_ON, Transition.SELF_TEST_DONE]
    assert wire.statusword() == SOD


@pytest.mark.parametrize(("transition", "start", "controlword", "statusword"), TABLE)
def test_transition(
    wire: Wire, transition: int | tuple[int, ...], start: str, controlword: int, statusword: int
) -> None:
    reach(wire, start)
    wire.node.transitions.clear()
    wire.controlword(controlword)
    assert wire.statusword() == statusword
    expected = transition if isinstance(transition, tuple) else (transition,)
    assert tuple(wire.node.transitions) == expected


def test_transitions_13_14_15(wire: Wire) -> None:
    to_fault(wire)
    assert Transition.FAULT_DETECTED in wire.node.transitions
    assert Transition.FAULT_REACTION_DONE in wire.node.transitions
    wire.controlword(0x0000)
    wire.controlword(0x0080)  # rising edge of bit 7
    assert wire.statusword() == SOD
    assert wire.node.transitions[-1] is Transition.FAULT_RESET


def test_fault_reset_needs_a_rising_edge(wire: Wire) -> None:
    reach(wire, "OE")
    wire.controlword(0x0080)  # bit 7 already set when the fault comes
    wire.write(0x2110, 1, bytes([Alarm.ENCODER.number]))
    assert wire.statusword() == FAULT  # encoder fault: torque off at once, no ramp
    wire.controlword(0x0080)  # still set: no edge
    assert wire.statusword() == FAULT
    wire.controlword(0x008F)  # still set, other bits changed: no edge
    assert wire.statusword() == FAULT
    wire.controlword(0x000F)  # enable operation is illegal in FAULT
    assert wire.statusword() == FAULT
    wire.controlword(0x008F)  # rising edge from 0x000F: reset whatever the other bits are
    assert wire.statusword() == SOD


@pytest.mark.parametrize(("start", "controlword"), ILLEGAL)
def test_illegal_command_leaves_state(wire: Wire, start: str, controlword: int) -> None:
    reach(wire, start)
    wire.controlword(controlword)
    assert wire.statusword() == STATUS[start]


def test_illegal_commands_counted(wire: Wire) -> None:
    wire.controlword(0x000F)  # enable operation from SWITCH ON DISABLED
    assert wire.node.drive_counters.commands_refused == 1
    assert int.from_bytes(wire.read(0x2120, 8)[4:8], "little") == 1


def test_switch_on_refused_without_main_power(wire: Wire) -> None:
    assert wire.write(0x2013, 0, b"\x00")[0] == 0x60
    wire.controlword(0x06)
    wire.sync()
    assert wire.statusword() == RTSO & ~0x0010 | 0x0080  # no voltage enabled; warning
    wire.controlword(0x07)
    assert wire.statusword() & 0x6F == 0x21  # still READY TO SWITCH ON


def test_quick_stop_option_2_returns_to_switch_on_disabled(wire: Wire) -> None:
    assert wire.write(0x605A, 0, (2).to_bytes(2, "little"))[0] == 0x60
    reach(wire, "QSA")
    wire.sync()
    assert wire.statusword() & 0x6F == 0x40
    assert Transition.QUICK_STOP_DISABLE in wire.node.transitions


@pytest.mark.parametrize(("option", "disabled"), [(2, True), (3, True), (4, True), (5, False), (6, False)])
def test_every_quick_stop_option_the_eds_declares_is_taken_and_ends_as_cia402_says(wire: Wire, option: int,
                                                                                  disabled: bool) -> None:
    """0x605A 1-4: stop, then SWITCH ON DISABLED; 5-8: stop and stay in QUICK STOP ACTIVE (CiA 402-2)."""
    assert wire.write(0x605A, 0, option.to_bytes(2, "little"))[0] == 0x60
    reach(wire, "QSA")
    wire.sync()
    wire.sync()
    assert wire.statusword() & 0x6F == (0x40 if disabled else 0x07)


def test_a_quick_stop_option_outside_the_eds_limits_is_refused(wire: Wire) -> None:
    answer = wire.write(0x605A, 0, (7).to_bytes(2, "little"))
    assert answer[0] == 0x80 and int.from_bytes(answer[4:8], "little") == AbortCode.VALUE_RANGE


def test_the_counters_record_answers_its_highest_subindex_at_subindex_0(wire: Wire) -> None:
    assert wire.read(0x2120, 0)[4] == 8


def test_decode_covers_every_command() -> None:
    assert decode(0x06, 0) is Command.SHUTDOWN
    assert decode(0x07, 0) is Command.SWITCH_ON
    assert decode(0x0F, 0) is Command.ENABLE_OPERATION
    assert decode(0x00, 0) is Command.DISABLE_VOLTAGE
    assert decode(0x02, 0) is Command.QUICK_STOP
    assert decode(0x80, 0x0F) is Command.FAULT_RESET
    assert decode(0x80, 0x80) is None


@pytest.mark.parametrize("state", list(State))
def test_statusword_pattern_shows_its_state(state: State) -> None:
    assert state_of(state.value | 0x0210) is state
