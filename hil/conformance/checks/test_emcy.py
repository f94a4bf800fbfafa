"""EMCY: one frame per error event with its code and the error register, and the error reset.

The event is the CSA12 command timeout (seed 000 §4.2 step 5 stops): the suite, as master, stops
its RPDOs while the drive is enabled and SYNC goes on. The frames of that one scenario are checked by
the tests below.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import can
import pytest

from hil.conformance.clauses import Clause, clause
from hil.conformance.options import Config
from hil.conformance.probe import CW_DISABLE_VOLTAGE, CW_FAULT_RESET, DriveProbe
from hil.conformance.tester import EMCY_BASE, frame_text, limit
from hil.servo_drive.cia402 import State

pytestmark = pytest.mark.hil_profile("drive")

RPDO_TIMEOUT = 0x8250  # CiA 301 Table 21: RPDO timeout
GENERIC = 0x01
COMMUNICATION = 0x10
QUIET_SYNCS = 20  # SYNCs in FAULT (no command) after the EMCY: no second one


@dataclass
class Scenario:
    fault: list[can.Message]  # EMCYs from the last command to QUIET_SYNCS SYNCs in FAULT
    reset: list[can.Message]  # EMCYs from the fault reset edge on
    register_in_fault: int  # 0x1001 read in FAULT
    code_in_fault: int  # 0x603F
    register_after: int
    code_after: int


@pytest.fixture(scope="module")
def scenario(drive: DriveProbe, hil_config: Config) -> Iterator[Scenario]:
    if hil_config.profile == "301":
        pytest.skip("the EMCY event of these cases is the CiA 402 command timeout: not in profile 301")
    tester = drive.tester
    is_emcy = tester.is_id(EMCY_BASE + drive.node)
    drive.widen_rpdo_deadlines()  # the timeout comes when the suite stops its RPDOs, not when it stalls
    drive.start_master()
    try:
        drive.go(State.OPERATION_ENABLED)
        mark = drive.silence()
        position, _ = drive.wait_state(State.FAULT, mark, limit(5.0) + 200 * drive.period)
        drive.tpdo_after(drive.feedback_kind, position, syncs=QUIET_SYNCS)
        fault = tester.frames(mark, is_emcy)
        register_in_fault = tester.read_int(drive.node, 0x1001)
        code_in_fault = tester.read_int(drive.node, 0x603F)
        drive.hold(CW_DISABLE_VOLTAGE, State.FAULT, syncs=2)
        reset_mark = drive.command(CW_FAULT_RESET)
        position, _ = drive.wait_state(State.SWITCH_ON_DISABLED, reset_mark, limit(2.0) + 20 * drive.period)
        drive.tpdo_after(drive.feedback_kind, position, syncs=5)
        reset = tester.frames(reset_mark, is_emcy)
        drive.apply(CW_DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED)
        yield Scenario(fault, reset, register_in_fault, code_in_fault, tester.read_int(drive.node, 0x1001),
                       tester.read_int(drive.node, 0x603F))
    finally:
        drive.stop_master()


def fields(msg: can.Message) -> tuple[int, int]:
    data = bytes(msg.data)
    return int.from_bytes(data[0:2], "little"), data[2]


@clause(Clause.EMCY_CODE)
def test_emcy_code_and_error_register(scenario: Scenario, drive: DriveProbe) -> None:
    """EMCY 0x8250 (RPDO timeout), error register with generic and communication bits, as 0x1001"""
    assert scenario.fault, "no EMCY frame for the command timeout"
    msg = scenario.fault[0]
    drive.decode("EMCY", msg)  # the DBC's layout: 8 bytes
    code, register = fields(msg)
    assert code == RPDO_TIMEOUT, f"EMCY {frame_text(msg)}: code 0x{code:04X}, expected 0x{RPDO_TIMEOUT:04X}"
    assert register & GENERIC and register & COMMUNICATION, (
        f"EMCY {frame_text(msg)}: error register 0x{register:02X}, expected bits 0 (generic) and 4 (communication)")
    assert register == scenario.register_in_fault, (
        f"EMCY error register 0x{register:02X}, 0x1001 reads 0x{scenario.register_in_fault:02X}")
    assert scenario.code_in_fault == RPDO_TIMEOUT, f"0x603F = 0x{scenario.code_in_fault:04X} in FAULT"


@clause(Clause.EMCY_ONCE)
def test_one_emcy_per_event(scenario: Scenario) -> None:
    """one EMCY for the event, none more while it stays latched"""
    assert len(scenario.fault) == 1, (
        f"{len(scenario.fault)} EMCY frames for one command timeout ({QUIET_SYNCS} SYNCs in FAULT): "
        f"{[frame_text(m) for m in scenario.fault[:6]]}")


@clause(Clause.EMCY_RESET)
def test_error_reset_emcy(scenario: Scenario) -> None:
    """the servo reset sends one EMCY 0x0000 with register 0; 0x1001 and 0x603F read 0"""
    assert [fields(m) for m in scenario.reset] == [(0, 0)], (
        f"EMCYs after the fault reset: {[frame_text(m) for m in scenario.reset]}, expected one 0000 00")
    assert (scenario.register_after, scenario.code_after) == (0, 0), (
        f"after the reset 0x1001 = 0x{scenario.register_after:02X}, 0x603F = 0x{scenario.code_after:04X}")
