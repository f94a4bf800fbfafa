"""CiA 402 option codes, modes and halt: the quick stop option code 0x605A (each code within the
EDS limits behaves as CiA 402 defines it, each outside them is refused), the fault reaction option
code 0x605E if offered, every mode of 0x6502 taken by 0x6060 and shown in 0x6061, halt (bit 8)."""

from __future__ import annotations

import time

import canopen
import pytest

from hil.canopen.protocol import Controlword, State
from hil.conformance.checks.test_cia402 import mastered  # noqa: F401  (the module's master fixture)
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import Object, require
from hil.conformance.probe import CW_ENABLE, CW_QUICK_STOP, QUICK_STOP_OPTION, DriveProbe
from hil.conformance.tester import SdoAborted, limit

pytestmark = pytest.mark.hil_profile("drive")

# 0x605A: 0 disable drive function, 1-4 stop then SWITCH ON DISABLED, 5-8 stop and stay in QUICK STOP ACTIVE
QUICK_STOP_END = {0: State.SWITCH_ON_DISABLED, **{c: State.SWITCH_ON_DISABLED for c in range(1, 5)},
                  **{c: State.QUICK_STOP_ACTIVE for c in range(5, 9)}}
# 0x6502 bit -> mode number of 0x6060 (CiA 402-2): pp, vl, pv, tq, (reserved), hm, ip, csp, csv, cst, cstca
MODE_BITS = {0: 1, 1: 2, 2: 3, 3: 4, 5: 6, 6: 7, 7: 8, 8: 9, 9: 10, 10: 11}
MODE_NAMES = {1: "pp", 2: "vl", 3: "pv", 4: "tq", 6: "hm", 7: "ip", 8: "csp", 9: "csv", 10: "cst", 11: "cstca"}
MODES, DISPLAY = int(Object.MODES_OF_OPERATION), int(Object.MODES_DISPLAY)


def _limits(eds: canopen.ObjectDictionary) -> tuple[int, int]:
    var = require(eds, QUICK_STOP_OPTION, 0, "quick stop option code")
    return (var.min if var.min is not None else -32768), (var.max if var.max is not None else 32767)


@pytest.mark.parametrize("code", sorted(QUICK_STOP_END), ids=[f"option-{c}" for c in sorted(QUICK_STOP_END)])
@clause(Clause.DS402_QUICK_STOP_OPTION)
def test_quick_stop_option(mastered: DriveProbe, node_eds: canopen.ObjectDictionary, code: int) -> None:  # noqa: F811
    """0x605A = code: within the EDS limits, quick stop from OPERATION ENABLED ends as the code says;
    outside them, refused"""
    drive = mastered
    low, high = _limits(node_eds)
    drive.go(State.SWITCH_ON_DISABLED)
    try:
        drive.tester.write_int(drive.node, QUICK_STOP_OPTION, 0, code, 2)
        taken = True
    except SdoAborted:
        taken = False
    try:
        if not low <= code <= high:
            assert not taken, f"0x605A = {code}, outside the EDS limits {low}..{high}, was taken"
            return
        assert taken, f"0x605A = {code}, within the EDS limits {low}..{high}, was refused"
        drive.go(State.OPERATION_ENABLED)
        expected = QUICK_STOP_END[code]
        state, word = drive.apply(CW_QUICK_STOP, expected)
        if expected is State.SWITCH_ON_DISABLED:  # may pass through QUICK STOP ACTIVE while it stops
            state, word = drive.hold(CW_QUICK_STOP, expected, syncs=2)
        assert state is expected, (
            f"0x605A = {code}: after quick stop statusword 0x{word:04X}, expected {expected.label}")
    finally:
        drive.tester.write_int(drive.node, QUICK_STOP_OPTION, 0, 6, 2)  # the master fixture's setting
        drive.go(State.SWITCH_ON_DISABLED)


@clause(Clause.DS402_FAULT_REACTION_OPTION)
def test_fault_reaction_option(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """0x605E readable and within the EDS limits"""
    var = require(node_eds, int(Object.FAULT_REACTION_OPTION), 0, "fault reaction option code")
    value = drive.tester.read_int(drive.node, var.index, signed=True)
    assert (var.min is None or value >= var.min) and (var.max is None or value <= var.max), f"0x605E = {value}"


def _display(drive: DriveProbe, want: int) -> int:
    deadline = time.monotonic() + limit(0.5)
    while True:
        shown = drive.tester.read_int(drive.node, DISPLAY, signed=True)
        if shown == want or time.monotonic() > deadline:
            return shown
        time.sleep(0.02)


@pytest.mark.parametrize("mode", sorted(MODE_NAMES), ids=[f"mode-{MODE_NAMES[m]}" for m in sorted(MODE_NAMES)])
@clause(Clause.DS402_MODES)
def test_mode_of_operation(mastered: DriveProbe, node_eds: canopen.ObjectDictionary, mode: int) -> None:  # noqa: F811
    """0x6060 = mode in SWITCH ON DISABLED: shown by 0x6061 if 0x6502 lists it, else refused or not shown"""
    drive = mastered
    require(node_eds, int(Object.SUPPORTED_MODES), 0, "supported drive modes")
    supported = drive.tester.read_int(drive.node, int(Object.SUPPORTED_MODES))
    listed = any(MODE_BITS[b] == mode for b in MODE_BITS if supported >> b & 1)
    drive.go(State.SWITCH_ON_DISABLED)
    original = drive.tester.read_int(drive.node, MODES, signed=True)
    try:
        try:
            drive.tester.write_int(drive.node, MODES, 0, mode, 1)
            taken = True
        except SdoAborted:
            taken = False
        shown = _display(drive, mode) if taken else drive.tester.read_int(drive.node, DISPLAY, signed=True)
        if listed:
            assert taken and shown == mode, (f"{MODE_NAMES[mode]} ({mode}) is in 0x6502 = 0x{supported:08X}: "
                                             f"{'taken' if taken else 'refused'}, 0x6061 shows {shown}")
        else:
            assert shown != mode, f"{MODE_NAMES[mode]} ({mode}) is not in 0x6502 = 0x{supported:08X}, 0x6061 shows it"
    finally:
        drive.tester.write_int(drive.node, MODES, 0, original, 1)


@clause(Clause.DS402_HALT)
def test_halt_keeps_state(mastered: DriveProbe) -> None:  # noqa: F811
    """OPERATION ENABLED, controlword 0x010F (halt): still OPERATION ENABLED; 0x000F: still enabled"""
    drive = mastered
    drive.go(State.OPERATION_ENABLED)
    state, word = drive.hold(CW_ENABLE | Controlword.HALT, State.OPERATION_ENABLED)
    assert state is State.OPERATION_ENABLED, f"halt: statusword 0x{word:04X}"
    state, word = drive.hold(CW_ENABLE, State.OPERATION_ENABLED)
    assert state is State.OPERATION_ENABLED, f"halt cleared: statusword 0x{word:04X}"
    drive.go(State.SWITCH_ON_DISABLED)
