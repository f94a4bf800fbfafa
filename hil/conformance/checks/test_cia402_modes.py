"""CiA 402 modes in motion (CiA 402-2): the mode display follows each supported mode while enabled;
profile position reaches its target with target reached; profile velocity reaches its speed; homing
attains; halt stops a profile velocity move. A mode the EDS's 0x6502 does not list is skipped, saying so.

The suite is the drive's master (the mastered fixture of test_cia402.py: RPDO1 and SYNC every period);
set-points go by SDO, the controlword by RPDO1, the statusword and actual values are read by SDO.
The motor must be able to turn (hil drive --mech inertia, or a plant): a drive with torque and no
mechanics is skipped where its position or speed does not move at all, as test_cia402.py's feedback
case does."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import canopen
import pytest

from hil.canopen.protocol import Controlword, State, Statusword
from hil.conformance.checks.test_cia402 import mastered  # noqa: F401  (the module's master fixture)
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import Object, require, size_of
from hil.conformance.probe import CW_ENABLE, DriveProbe
from hil.conformance.tester import SdoAborted, limit

pytestmark = pytest.mark.hil_profile("drive")

PP, PV, HM = 1, 3, 6  # 0x6060 values (CiA 402-2)
MODE_NAMES = {1: "pp", 2: "vl", 3: "pv", 4: "tq", 6: "hm", 7: "ip", 8: "csp", 9: "csv", 10: "cst", 11: "cstca"}
NEW_SETPOINT = 1 << 4  # pp: new set-point; homing: start (0x6040 bit 4)
SETPOINT_ACK = ATTAINED = 1 << 12  # pp: set-point acknowledge; homing: attained (0x6041 bit 12)
HOMING_ERROR = 1 << 13
REACHED = int(Statusword.TARGET_REACHED)
HALT = int(Controlword.HALT)
HOME_HERE = (35, 37)  # homing methods that take the current position as home (37 in today's CiA 402-2)
PP_DISTANCE = 4000  # counts: a short move (half a turn of hil's 8192-count encoder)
PV_SPEED = 300  # rpm
MOVE_LIMIT = 5.0  # s for a move, a speed or a homing to be reached (times HIL_TIME_SCALE)
OBJ = Object


def supported_modes(eds: canopen.ObjectDictionary) -> int:
    var = require(eds, int(OBJ.SUPPORTED_MODES), 0, "supported drive modes")
    if not isinstance(var.default, int):
        pytest.skip("the EDS gives 0x6502 no default: which modes it supports is not declared")
    return var.default


def require_mode(eds: canopen.ObjectDictionary, mode: int) -> None:
    """Skip unless the EDS's 0x6502 lists ``mode`` (bit mode - 1)."""
    supported = supported_modes(eds)
    if not supported >> (mode - 1) & 1:
        pytest.skip(f"the EDS's 0x6502 = 0x{supported:08X} does not list {MODE_NAMES[mode]} ({mode}): not offered")


def write(drive: DriveProbe, eds: canopen.ObjectDictionary, obj: int, value: int, sub: int = 0) -> None:
    """An object the case needs, written with its EDS size; skip when the EDS lacks it."""
    var = require(eds, obj, sub)
    drive.tester.write_int(drive.node, obj, sub, value, size_of(var) or 4)


def read(drive: DriveProbe, obj: int, signed: bool = True) -> int:
    return drive.tester.read_int(drive.node, obj, signed=signed)


def until(condition: Callable[[], int | bool], seconds: float = MOVE_LIMIT) -> bool:
    """Poll ``condition`` (SDO reads) until it holds or the limit passes."""
    deadline = time.monotonic() + limit(seconds)
    while True:
        if condition():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)


def statusword(drive: DriveProbe) -> int:
    return read(drive, int(OBJ.STATUSWORD), signed=False)


@pytest.fixture
def in_mode(mastered: DriveProbe, node_eds: canopen.ObjectDictionary) -> Iterator[Callable[[int], DriveProbe]]:  # noqa: F811
    """Select a mode (in SWITCH ON DISABLED, checked in 0x6061), then OPERATION ENABLED; afterwards
    SWITCH ON DISABLED and the power-on mode again."""
    drive = mastered
    drive.go(State.SWITCH_ON_DISABLED)
    original = read(drive, int(OBJ.MODES_OF_OPERATION))

    def select(mode: int) -> DriveProbe:
        require_mode(node_eds, mode)
        drive.tester.write_int(drive.node, int(OBJ.MODES_OF_OPERATION), 0, mode, 1)
        assert until(lambda: read(drive, int(OBJ.MODES_DISPLAY)) == mode, 0.5), (
            f"0x6060 = {mode}: 0x6061 shows {read(drive, int(OBJ.MODES_DISPLAY))}")
        drive.go(State.OPERATION_ENABLED)
        return drive

    try:
        yield select
    finally:
        drive.command(CW_ENABLE)
        drive.go(State.SWITCH_ON_DISABLED)
        drive.tester.write_int(drive.node, int(OBJ.MODES_OF_OPERATION), 0, original, 1)


def moved(drive: DriveProbe, start: int) -> bool:
    return read(drive, int(OBJ.POSITION_ACTUAL)) != start


@clause(Clause.DS402_MODE_SWITCH)
def test_mode_display_follows_while_enabled(mastered: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:  # noqa: F811
    """OPERATION ENABLED: 0x6060 set to each mode 0x6502 lists, one after another: 0x6061 shows each, the
    drive stays enabled"""
    drive = mastered
    supported = supported_modes(node_eds)
    modes = [m for m in sorted(MODE_NAMES) if supported >> (m - 1) & 1]
    if len(modes) < 2:
        pytest.skip(f"the EDS's 0x6502 = 0x{supported:08X} lists fewer than two modes: nothing to switch")
    drive.go(State.SWITCH_ON_DISABLED)
    original = read(drive, int(OBJ.MODES_OF_OPERATION))
    try:
        drive.go(State.OPERATION_ENABLED)
        for mode in modes:
            drive.tester.write_int(drive.node, int(OBJ.MODES_OF_OPERATION), 0, mode, 1)
            shown = read(drive, int(OBJ.MODES_DISPLAY))
            assert until(lambda m=mode: read(drive, int(OBJ.MODES_DISPLAY)) == m, 0.5), (  # type: ignore[misc]
                f"enabled, 0x6060 = {mode} ({MODE_NAMES[mode]}): 0x6061 shows {shown}")
        word = statusword(drive)
        assert word & 0x6F == State.OPERATION_ENABLED.value, f"after the mode changes statusword 0x{word:04X}"
    finally:
        drive.go(State.SWITCH_ON_DISABLED)
        drive.tester.write_int(drive.node, int(OBJ.MODES_OF_OPERATION), 0, original, 1)


@clause(Clause.DS402_PROFILE_POSITION)
def test_profile_position_reaches_target(in_mode: Callable[[int], DriveProbe],
                                         node_eds: canopen.ObjectDictionary) -> None:
    """pp: 0x607A = position + 4000 counts, bit 4 raised: set-point acknowledged (bit 12); bit 4 lowered: bit
    12 falls; then target reached (bit 10) with 0x6064 within 0x6067 of the target"""
    drive = in_mode(PP)
    start = read(drive, int(OBJ.POSITION_ACTUAL))
    target = start + PP_DISTANCE
    write(drive, node_eds, int(OBJ.TARGET_POSITION), target)
    drive.command(CW_ENABLE | NEW_SETPOINT)
    assert until(lambda: statusword(drive) & SETPOINT_ACK, 1.0), (
        f"new set-point (bit 4): no set-point acknowledge, statusword 0x{statusword(drive):04X}")
    drive.command(CW_ENABLE)
    assert until(lambda: not statusword(drive) & SETPOINT_ACK, 1.0), "bit 4 lowered: bit 12 still set"
    reached = until(lambda: statusword(drive) & REACHED and abs(read(drive, int(OBJ.POSITION_ACTUAL)) - target)
                    <= read(drive, int(OBJ.POSITION_WINDOW), signed=False))
    if not reached and not moved(drive, start):
        pytest.skip("pp: the position never moved: the drive has no mechanics attached (hil drive --mech inertia)")
    position, word = read(drive, int(OBJ.POSITION_ACTUAL)), statusword(drive)
    assert reached, (f"pp to {target} (from {start}): position {position}, statusword 0x{word:04X} "
                     f"(bit 10 {'set' if word & REACHED else 'clear'}) after {limit(MOVE_LIMIT):.0f} s")


@clause(Clause.DS402_PROFILE_VELOCITY)
def test_profile_velocity_reaches_speed(in_mode: Callable[[int], DriveProbe],
                                        node_eds: canopen.ObjectDictionary) -> None:
    """pv: 0x60FF = 300 rpm: target reached (bit 10) with 0x606C within 0x606D of it; 0x60FF = 0 again"""
    drive = in_mode(PV)
    window = read(drive, int(OBJ.VELOCITY_WINDOW), signed=False) if OBJ.VELOCITY_WINDOW in node_eds else 20
    write(drive, node_eds, int(OBJ.TARGET_VELOCITY), PV_SPEED)
    try:
        reached = until(lambda: statusword(drive) & REACHED
                        and abs(read(drive, int(OBJ.VELOCITY_ACTUAL)) - PV_SPEED) <= window)
        speed, word = read(drive, int(OBJ.VELOCITY_ACTUAL)), statusword(drive)
        if not reached and speed == 0:
            pytest.skip("pv: the speed never moved: the drive has no mechanics attached (hil drive --mech inertia)")
        assert reached, f"pv {PV_SPEED} rpm: velocity actual {speed} rpm, statusword 0x{word:04X}"
    finally:
        write(drive, node_eds, int(OBJ.TARGET_VELOCITY), 0)


@clause(Clause.DS402_HALT_STOPS)
def test_halt_stops_profile_velocity(in_mode: Callable[[int], DriveProbe],
                                     node_eds: canopen.ObjectDictionary) -> None:
    """pv at 300 rpm, then halt (bit 8): 0x606C falls to within 0x606D of 0, the drive stays OPERATION
    ENABLED; halt cleared: the speed comes back"""
    drive = in_mode(PV)
    window = read(drive, int(OBJ.VELOCITY_WINDOW), signed=False) if OBJ.VELOCITY_WINDOW in node_eds else 20
    write(drive, node_eds, int(OBJ.TARGET_VELOCITY), PV_SPEED)
    try:
        if not until(lambda: abs(read(drive, int(OBJ.VELOCITY_ACTUAL)) - PV_SPEED) <= window):
            speed = read(drive, int(OBJ.VELOCITY_ACTUAL))
            if speed == 0:
                pytest.skip("pv: the speed never moved: the drive has no mechanics attached")
            raise AssertionError(f"pv {PV_SPEED} rpm not reached before the halt: {speed} rpm")
        drive.command(CW_ENABLE | HALT)
        stopped = until(lambda: abs(read(drive, int(OBJ.VELOCITY_ACTUAL))) <= window)
        word = statusword(drive)
        assert stopped, f"halt in pv: velocity actual still {read(drive, int(OBJ.VELOCITY_ACTUAL))} rpm"
        assert word & 0x6F == State.OPERATION_ENABLED.value, f"halt in pv: statusword 0x{word:04X}, not enabled"
        drive.command(CW_ENABLE)
        assert until(lambda: abs(read(drive, int(OBJ.VELOCITY_ACTUAL)) - PV_SPEED) <= window), (
            f"halt cleared: velocity actual {read(drive, int(OBJ.VELOCITY_ACTUAL))} rpm, not {PV_SPEED}")
    finally:
        write(drive, node_eds, int(OBJ.TARGET_VELOCITY), 0)


@clause(Clause.DS402_HOMING)
def test_homing_attains(in_mode: Callable[[int], DriveProbe], node_eds: canopen.ObjectDictionary) -> None:
    """homing with method 37 (or 35, as the EDS limits allow) and home offset 1234: bit 4 raised, homing
    attained (bit 12) and reached (bit 10), no error (bit 13); 0x6064 then 1234"""
    method_var = require(node_eds, int(OBJ.HOMING_METHOD), 0, "homing method")
    methods = [m for m in (37, 35) if (method_var.min is None or m >= method_var.min)
               and (method_var.max is None or m <= method_var.max)]
    if not methods:
        pytest.skip(f"the EDS limits 0x6098 to {method_var.min}..{method_var.max}: no method 35 or 37")
    drive = in_mode(HM)
    offset = 1234
    try:
        write(drive, node_eds, int(OBJ.HOMING_METHOD), methods[0])
    except SdoAborted:
        write(drive, node_eds, int(OBJ.HOMING_METHOD), methods[-1])
    write(drive, node_eds, int(OBJ.HOME_OFFSET), offset)
    drive.command(CW_ENABLE | NEW_SETPOINT)
    done = until(lambda: statusword(drive) & (ATTAINED | REACHED | HOMING_ERROR) in (ATTAINED | REACHED,
                                                                                   HOMING_ERROR))
    word = statusword(drive)
    drive.command(CW_ENABLE)
    assert done and not word & HOMING_ERROR, (
        f"homing: statusword 0x{word:04X} (bits 13 12 10 = {word >> 13 & 1} {word >> 12 & 1} {word >> 10 & 1}, "
        "expected 0 1 1)")
    position = read(drive, int(OBJ.POSITION_ACTUAL))
    assert abs(position - offset) <= read(drive, int(OBJ.POSITION_WINDOW), signed=False), (
        f"homing on the current position with home offset {offset}: 0x6064 = {position}")
    write(drive, node_eds, int(OBJ.HOME_OFFSET), 0)
