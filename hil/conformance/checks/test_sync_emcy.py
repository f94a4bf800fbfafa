"""SYNC consumer COB-ID (0x1005), the optional SYNC objects (0x1007, 0x1019), the EMCY COB-ID (0x1014)
and inhibit time (0x1015). An EMCY is provoked without a fault: an RPDO one byte too long (EMCY 0x8220)."""

from __future__ import annotations

import time

import canopen
import pytest

from hil.canopen.errors import AbortCode
from hil.canopen.pdo import COB_ID_INVALID
from hil.canopen.protocol import COB_ID_MASK, NODE_ID_MAX, CommObject
from hil.conformance.checks.test_pdo import sync_cycles
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import Object, require
from hil.conformance.probe import NMT_PRE_OPERATIONAL, NMT_START, DriveProbe
from hil.conformance.tester import EMCY_BASE, SYNC_ID, TPDO_BASES, frame_text, limit

pytestmark = pytest.mark.hil_profile("drive")

COB_ID_SYNC, COB_ID_EMCY = int(CommObject.COB_ID_SYNC), int(CommObject.COB_ID_EMCY)
OTHER_SYNC = EMCY_BASE + 0x7F  # an identifier no node of the suite's buses uses (node 127's EMCY)


@clause(Clause.SYNC_COB_ID)
def test_sync_follows_0x1005(drive: DriveProbe) -> None:
    """0x1005 set to another identifier: SYNC on 0x080 produces no TPDO1, SYNC on the new one does"""
    tester, node = drive.tester, drive.node
    tpdo1 = TPDO_BASES[0] + node
    tester.nmt(NMT_PRE_OPERATIONAL, node)
    tester.write_int(node, COB_ID_SYNC, 0, OTHER_SYNC, 4)
    try:
        tester.nmt(NMT_START, node)
        time.sleep(limit(0.05))
        start, end = sync_cycles(tester, 4, drive.period)
        old = tester.frames(start, tester.is_id(tpdo1), end)
        start = tester.mark()
        for _ in range(4):
            tester.send(OTHER_SYNC)
            time.sleep(drive.period)
        tester.wait_for(tester.is_id(tpdo1), limit(1.0), start, f"TPDO1 after SYNC on 0x{OTHER_SYNC:03X}")
        time.sleep(limit(0.05))
        new = tester.frames(start, tester.is_id(tpdo1))
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
        tester.write_int(node, COB_ID_SYNC, 0, SYNC_ID, 4)
    assert not old, f"{len(old)} TPDO1 after SYNC on 0x{SYNC_ID:03X}, which 0x1005 no longer names"
    assert len(new) == 4, f"{len(new)} TPDO1 for 4 SYNCs on 0x{OTHER_SYNC:03X} (0x1005)"


@pytest.mark.parametrize("index", [int(Object.SYNC_WINDOW), int(Object.SYNC_COUNTER_OVERFLOW)],
                         ids=["window-0x1007", "counter-0x1019"])
@clause(Clause.SYNC_OPTIONAL)
def test_optional_sync_object(drive: DriveProbe, node_eds: canopen.ObjectDictionary, index: int) -> None:
    """the synchronous window length / SYNC counter overflow value: read, written, read back (0x1019: 1 refused)"""
    require(node_eds, index, 0)
    tester, node = drive.tester, drive.node
    size = 4 if index == Object.SYNC_WINDOW else 1
    original = tester.read_int(node, index)
    try:
        tester.write_int(node, index, 0, 0, size)
        assert tester.read_int(node, index) == 0
        if index == Object.SYNC_COUNTER_OVERFLOW:  # 1 and 241..255 are reserved
            code = None
            try:
                tester.write_int(node, index, 0, 1, 1)
            except AssertionError as exc:
                code = getattr(exc, "code", -1)
            assert code == AbortCode.VALUE_RANGE, f"0x1019 = 1 (reserved): {code}"
    finally:
        tester.write_int(node, index, 0, original, size)


def provoke_emcy(drive: DriveProbe) -> tuple[int, list[str]]:
    """The controlword's RPDO one byte too long, in OPERATIONAL; the log mark and the EMCYs seen (any COB-ID)."""
    tester = drive.tester
    kind = drive.control_kind
    start = tester.mark()
    tester.send(drive.cob(kind), drive.encode(kind, Controlword=0) + b"\0")
    time.sleep(limit(0.2))
    emcys = tester.frames(start, lambda m: EMCY_BASE < m.arbitration_id <= EMCY_BASE + NODE_ID_MAX)
    return start, [frame_text(m) for m in emcys]


@clause(Clause.EMCY_COB_ID)
def test_emcy_cob_id(drive: DriveProbe) -> None:
    """EMCY on 0x1014's identifier; with 0x1014 bit 31 set no EMCY; cleared again, EMCY again"""
    tester, node = drive.tester, drive.node
    cob = tester.read_int(node, COB_ID_EMCY)
    assert cob & COB_ID_MASK == EMCY_BASE + node, f"0x1014 = 0x{cob:08X}, expected 0x{EMCY_BASE + node:X} (EDS)"
    tester.nmt(NMT_START, node)
    try:
        time.sleep(limit(0.05))
        _, first = provoke_emcy(drive)
        tester.write_int(node, COB_ID_EMCY, 0, cob | COB_ID_INVALID, 4)
        _, off = provoke_emcy(drive)
        tester.write_int(node, COB_ID_EMCY, 0, cob, 4)
        _, again = provoke_emcy(drive)
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
        drive.reset()
    want = f"{EMCY_BASE + node:03X}#"
    assert len(first) == 1 and first[0].startswith(want), f"EMCY for a long RPDO: {first}, expected one on {want}"
    assert not off, f"EMCY with 0x1014 bit 31 set: {off}"
    assert len(again) == 1 and again[0].startswith(want), f"EMCY after 0x1014 valid again: {again}"


@clause(Clause.EMCY_INHIBIT)
def test_emcy_inhibit_time(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """0x1015 = 200 ms (2000 x 100 us): two EMCY events 10 ms apart, the second EMCY not before 200 ms"""
    require(node_eds, int(Object.EMCY_INHIBIT), 0, "inhibit time EMCY")
    tester, node = drive.tester, drive.node
    tester.write_int(node, int(Object.EMCY_INHIBIT), 0, 2000, 2)
    tester.nmt(NMT_START, node)
    try:
        kind = drive.control_kind
        start = tester.mark()
        for _ in range(2):
            tester.send(drive.cob(kind), drive.encode(kind, Controlword=0) + b"\0")
            time.sleep(0.01)
        time.sleep(limit(0.5))
        emcys = tester.frames(start, tester.is_id(EMCY_BASE + node))
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
        drive.reset()
    assert emcys, "no EMCY for two long RPDOs"
    if len(emcys) > 1:
        gap = float(emcys[1].timestamp) - float(emcys[0].timestamp)
        assert gap >= 0.2 - 0.005, f"two EMCYs {gap * 1000:.1f} ms apart, the inhibit time is 200 ms"
