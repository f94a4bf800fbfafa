"""NMT state machine (CCT groups state and transition): every command from every state, a boot-up
after each reset, what each reset restores, and an unknown command ignored (CiA 301 §7.3.2)."""

from __future__ import annotations

import canopen
import pytest
from canopen.objectdictionary import ODVariable

from hil.conformance.checks.test_nmt import NAMES, heartbeat_wait, settled_state
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import size_of, variable, variables, writable
from hil.conformance.probe import (
    HB_OPERATIONAL,
    HB_PRE_OPERATIONAL,
    HB_STOPPED,
    HEARTBEAT_TIME,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STOP,
    DriveProbe,
)
from hil.conformance.tester import frame_text, limit

pytestmark = pytest.mark.hil_profile("drive")

ENTER = {HB_PRE_OPERATIONAL: NMT_PRE_OPERATIONAL, HB_OPERATIONAL: NMT_START, HB_STOPPED: NMT_STOP}
AFTER = {NMT_START: HB_OPERATIONAL, NMT_STOP: HB_STOPPED, NMT_PRE_OPERATIONAL: HB_PRE_OPERATIONAL}
COMMAND_NAMES = {NMT_START: "start", NMT_STOP: "stop", NMT_PRE_OPERATIONAL: "pre-operational",
                 NMT_RESET_NODE: "reset-node", NMT_RESET_COMMUNICATION: "reset-comm"}
STATE_IDS = {HB_PRE_OPERATIONAL: "pre-operational", HB_OPERATIONAL: "operational", HB_STOPPED: "stopped"}
TRANSITIONS = [(source, command) for source in ENTER for command in COMMAND_NAMES]
UNKNOWN_COMMAND = 0x03  # no NMT command specifier (CiA 301 Table 38 lists 01, 02, 80, 81, 82)
COMMUNICATION_AREA = range(0x1000, 0x2000)


def enter(drive: DriveProbe, state: int) -> None:
    start = drive.tester.mark()
    drive.tester.nmt(ENTER[state], drive.node)
    got = settled_state(drive, start)
    assert got == state, f"setting up {NAMES[state]}: NMT {ENTER[state]:02X} gave state {got:02X}"


def reset_and_boot(drive: DriveProbe, command: int) -> list[int]:
    """NMT reset; asserts one boot-up, returns the heartbeat states after it."""
    tester = drive.tester
    start = tester.mark()
    tester.nmt(command, drive.node)
    # (a heartbeat may leave before the node takes the command: the boot-up is the first 00 frame)
    pos, _ = tester.wait_for(lambda m: tester.is_heartbeat(drive.node)(m) and bytes(m.data) == b"\x00", limit(3.0),
                             start, f"boot-up (700+id: 00) after NMT {command:02X}")
    states = tester.heartbeat_states(drive.node, 2, pos + 1, heartbeat_wait(drive))
    boots = tester.frames(start, lambda m: tester.is_heartbeat(drive.node)(m) and bytes(m.data) == b"\x00")
    assert len(boots) == 1 or states[0] == 0, (
        f"{len(boots)} boot-ups for one NMT {command:02X}: {[frame_text(b) for b in boots]}")
    return states


@pytest.mark.parametrize(("source", "command"), TRANSITIONS,
                         ids=[f"{STATE_IDS[s]}-{COMMAND_NAMES[c]}" for s, c in TRANSITIONS])
@clause(Clause.NMT_TRANSITION)
def test_nmt_transition(drive: DriveProbe, source: int, command: int) -> None:
    """the NMT command from the state: the state after it (heartbeat), or boot-up then PRE-OPERATIONAL"""
    enter(drive, source)
    if command in AFTER:
        start = drive.tester.mark()
        drive.tester.nmt(command, drive.node)
        got = settled_state(drive, start)
        assert got == AFTER[command], (f"{NAMES[source]} + NMT {COMMAND_NAMES[command]}: state {got:02X} "
                                       f"({NAMES.get(got, '?')}), expected {AFTER[command]:02X}")
        return
    states = reset_and_boot(drive, command)
    assert states == [HB_PRE_OPERATIONAL] * 2, f"after the boot-up from {NAMES[source]}: states {states}"


def application_parameter(eds: canopen.ObjectDictionary) -> tuple[ODVariable, int] | None:
    """A read-write integer parameter outside the communication area with a default and limits, and a
    value within its limits other than the default (profile area first)."""
    for area in (range(0x6000, 0xA000), range(0x2000, 0x6000)):
        for index in (i for i in sorted(eds) if i in area):
            for var in variables(eds, index):
                if not (writable(var) and "r" in var.access_type and isinstance(var.default, int)) or var.pdo_mappable:
                    continue
                if size_of(var) is None or var.min is None or var.max is None:
                    continue
                other = var.min if var.min != var.default else var.max
                if other != var.default:
                    return var, other
    return None


@clause(Clause.NMT_RESET_SCOPE)
def test_reset_scope(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """0x1017 and an application parameter changed; reset communication restores 0x1017 only, reset node both"""
    tester = drive.tester
    heartbeat = variable(node_eds, HEARTBEAT_TIME)
    found = application_parameter(node_eds)
    if heartbeat is None or not isinstance(heartbeat.default, int) or found is None:
        pytest.skip("the EDS declares no 0x1017 default or no read-write application parameter with limits")
    app, value = found
    size = size_of(app) or 4
    default = app.default
    assert isinstance(default, int)
    reset_and_boot(drive, NMT_RESET_NODE)
    tester.write_int(drive.node, HEARTBEAT_TIME, 0, heartbeat.default + 50, 2)
    tester.write_int(drive.node, app.index, app.subindex, value, size)
    reset_and_boot(drive, NMT_RESET_COMMUNICATION)
    name = f"0x{app.index:04X}:{app.subindex:02X} {app.name}"
    assert tester.read_int(drive.node, HEARTBEAT_TIME) == heartbeat.default, "reset communication kept 0x1017"
    kept = tester.read_int(drive.node, app.index, app.subindex, signed=value < 0 or default < 0)
    assert kept == value, f"reset communication changed {name} (outside 0x1000-0x1FFF) from {value} to {kept}"
    reset_and_boot(drive, NMT_RESET_NODE)
    now = tester.read_int(drive.node, app.index, app.subindex, signed=default < 0)
    assert now == default, f"reset node left {name} at {now}, its default is {default}"
    drive.heartbeat_time(read=True)


@clause(Clause.NMT_UNKNOWN_COMMAND)
def test_unknown_command_ignored(drive: DriveProbe) -> None:
    """NMT command 0x03 (none) in OPERATIONAL and PRE-OPERATIONAL: no state change, no boot-up"""
    tester = drive.tester
    for state in (HB_OPERATIONAL, HB_PRE_OPERATIONAL):
        enter(drive, state)
        start = tester.mark()
        tester.nmt(UNKNOWN_COMMAND, drive.node)
        got = settled_state(drive, start)
        boots = tester.frames(start, lambda m: tester.is_heartbeat(drive.node)(m) and bytes(m.data) == b"\x00")
        assert got == state and not boots, (
            f"NMT {UNKNOWN_COMMAND:02X} in {NAMES[state]}: state {got:02X}, {len(boots)} boot-ups")
