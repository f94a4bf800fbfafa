"""Frame layouts against the generated DBC (cantools): lengths, and decoded signals equal to the SDO values."""

from __future__ import annotations

import time

import pytest

from hil.conformance.clauses import Clause, clause
from hil.conformance.probe import CW_DISABLE_VOLTAGE, CW_SHUTDOWN, NMT_PRE_OPERATIONAL, NMT_START, DriveProbe
from hil.conformance.tester import SYNC_ID, limit

pytestmark = pytest.mark.hil_profile("drive")


@clause(Clause.LAYOUT_TPDO)
def test_tpdo_and_heartbeat_layouts(drive: DriveProbe) -> None:
    """the per-SYNC TPDO, the statusword TPDO and the heartbeat: the DBC's length; statusword, mode and
    NMT state as read by SDO"""
    tester = drive.tester
    node = drive.node
    statusword = tester.read_int(node, 0x6041)
    mode = tester.read_int(node, 0x6061, signed=True)
    start = tester.mark()
    tester.nmt(NMT_START, node)  # event-driven TPDOs (the statusword's) go out on entering OPERATIONAL
    try:
        time.sleep(limit(0.05))
        mark = tester.mark()
        tester.sync()
        _, sync = tester.wait_for(tester.is_id(SYNC_ID), limit(1.0), mark, "SYNC")
        assert len(sync.data) == drive.layouts.database(node).get_message_by_name("SYNC").length
        feedback, status = drive.feedback_kind, drive.status_kind
        _, t1 = tester.wait_for(tester.is_id(drive.cob(feedback)), limit(1.0), mark, feedback)
        _, t2 = tester.wait_for(tester.is_id(drive.cob(status)), limit(1.0), start, status)
        drive.decode(feedback, t1)
        two = drive.decode(status, t2)
        assert two["Statusword"] == statusword, (
            f"{status} statusword 0x{two['Statusword']:04X}, SDO 0x{statusword:04X}")
        assert two["Modes_Of_Operation_Display"] == mode, (
            f"{status} mode {two['Modes_Of_Operation_Display']}, SDO {mode}")
        _, beat = tester.wait_for(tester.is_heartbeat(node), limit(3 * drive.heartbeat_time() + 0.5), mark, "heartbeat")
        assert drive.decode("Heartbeat", beat)["NMT_State"] in (0x05, 0x7F)
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)


@clause(Clause.LAYOUT_RPDO)
def test_rpdo_encoded_with_the_dbc(drive: DriveProbe) -> None:
    """the controlword's RPDO built by the DBC (Controlword = 6): 0x6040 reads 6 after the SYNC"""
    tester = drive.tester
    node = drive.node
    kind = drive.control_kind
    tester.nmt(NMT_START, node)
    try:
        time.sleep(limit(0.05))
        tester.send(drive.cob(kind), drive.encode(kind, Controlword=CW_SHUTDOWN))
        tester.sync()
        time.sleep(limit(0.05))
        assert tester.read_int(node, 0x6040) == CW_SHUTDOWN, f"the {kind} controlword did not reach 0x6040"
        tester.send(drive.cob(kind), drive.encode(kind, Controlword=CW_DISABLE_VOLTAGE))
        tester.sync()
        time.sleep(limit(0.05))
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
