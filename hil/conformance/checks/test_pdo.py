"""PDO: synchronous TPDOs after every SYNC within the deadline, only in OPERATIONAL; mapping and
transmission type changed through SDO take effect."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from hil.canopen.protocol import COB_ID_MASK
from hil.conformance.clauses import Clause, clause
from hil.conformance.options import Config
from hil.conformance.probe import NMT_PRE_OPERATIONAL, NMT_START, DriveProbe
from hil.conformance.tester import SYNC_ID, TPDO_BASES, Tester, frame_text, limit, tolerance

pytestmark = pytest.mark.hil_profile("drive")

VALID_OFF = 0x8000_0000
SYNCS = 30


@dataclass(frozen=True)
class Tpdo:
    number: int
    cob_id: int
    trans_type: int
    length: int  # bytes, from the mapping


def tpdos(tester: Tester, node: int) -> list[Tpdo]:
    """The node's valid TPDOs as its object dictionary says (0x1800.., 0x1A00..)."""
    found = []
    for n in range(4):
        try:
            cob = tester.read_int(node, 0x1800 + n, 1)
        except AssertionError:
            continue  # TPDO n+1 does not exist
        if cob & VALID_OFF:
            continue
        trans = tester.read_int(node, 0x1800 + n, 2)
        count = tester.read_int(node, 0x1A00 + n, 0)
        bits = sum(tester.read_int(node, 0x1A00 + n, s) & 0xFF for s in range(1, count + 1))
        found.append(Tpdo(n + 1, cob & COB_ID_MASK, trans, bits // 8))
    return found


def sync_cycles(tester: Tester, count: int, period: float) -> tuple[int, int]:
    """Send ``count`` SYNCs ``period`` apart; the log marks around them, the end once all ``count`` came
    back from the bus and one period more passed (for the last SYNC's TPDOs, late on a loaded machine)."""
    start = tester.mark()
    for _ in range(count):
        tester.sync()
        time.sleep(period)
    position = start
    for k in range(count):
        position, _ = tester.wait_for(tester.is_id(SYNC_ID), limit(1.0), position, f"SYNC {k + 1} of {count} back")
        position += 1
    time.sleep(period + tolerance(0.005))
    return start, tester.mark()


@pytest.fixture
def operational(drive: DriveProbe) -> Iterator[DriveProbe]:
    drive.tester.nmt(NMT_START, drive.node)
    time.sleep(limit(0.05))
    try:
        yield drive
    finally:
        drive.tester.nmt(NMT_PRE_OPERATIONAL, drive.node)


@clause(Clause.PDO_STATE)
def test_no_tpdo_in_pre_operational(drive: DriveProbe) -> None:
    """PRE-OPERATIONAL: SYNC produces no TPDO"""
    tester = drive.tester
    tester.nmt(NMT_PRE_OPERATIONAL, drive.node)
    cobs = {base + drive.node for base in TPDO_BASES}
    start, end = sync_cycles(tester, 5, drive.period)
    got = tester.frames(start, lambda m: m.arbitration_id in cobs, end)
    assert not got, f"TPDOs in PRE-OPERATIONAL: {[frame_text(m) for m in got[:5]]}"


@clause(Clause.PDO_SYNC)
def test_tpdos_after_every_sync(operational: DriveProbe, hil_config: Config) -> None:
    """every synchronous TPDO once between two SYNCs, its length as mapped, within the deadline"""
    drive = operational
    tester = drive.tester
    cyclic = [t for t in tpdos(tester, drive.node) if t.trans_type == 1]
    assert cyclic, "no TPDO with transmission type 1 (synchronous, every SYNC)"
    start, _ = sync_cycles(tester, SYNCS, drive.period)
    deadline = tolerance(hil_config.pdo_deadline)
    wanted = {t.cob_id for t in cyclic}
    stop = time.monotonic() + limit(1.0) + deadline
    while time.monotonic() < stop:  # the last ones may still be on their way
        if all(len(tester.frames(start, tester.is_id(c))) >= SYNCS for c in wanted):
            break
        time.sleep(0.01)
    time.sleep(drive.period)  # and nothing more may come
    log = tester.frames(start)
    syncs = [m for m in log if m.arbitration_id == SYNC_ID]
    assert len(syncs) == SYNCS, f"{len(syncs)} of {SYNCS} SYNCs came back from the bus"
    problems = []
    late = []
    for tpdo in cyclic:
        mine = [m for m in log if m.arbitration_id == tpdo.cob_id]
        if len(mine) != SYNCS:
            problems.append(f"{len(mine)} TPDO{tpdo.number} (0x{tpdo.cob_id:03X}) for {SYNCS} SYNCs")
        problems += [f"TPDO{tpdo.number} {frame_text(m)} is not {tpdo.length} bytes" for m in mine
                     if len(m.data) != tpdo.length][:3]
        # one per SYNC, in order: the k-th TPDO answers the k-th SYNC, and never before it
        for k, (sync, msg) in enumerate(zip(syncs, mine, strict=False)):
            delay = float(msg.timestamp) - float(sync.timestamp)
            if delay < 0:
                problems.append(f"TPDO{tpdo.number} number {k} before SYNC {k}")
            elif delay > deadline:
                late.append(round(delay * 1000, 2))
    assert not problems, "; ".join(problems[:8])
    assert not late, f"TPDOs later than {deadline * 1000:.1f} ms after their SYNC: {late} ms"


@clause(Clause.PDO_TRANSMISSION_TYPE)
def test_transmission_type_n(drive: DriveProbe) -> None:
    """TPDO1 with transmission type 2: on every second SYNC"""
    tester = drive.tester
    node = drive.node
    tester.nmt(NMT_PRE_OPERATIONAL, node)
    cob = tester.read_int(node, 0x1800, 1)
    trans = tester.read_int(node, 0x1800, 2)
    try:
        tester.write_int(node, 0x1800, 1, cob | VALID_OFF, 4)
        tester.write_int(node, 0x1800, 2, 2, 1)
        tester.write_int(node, 0x1800, 1, cob & ~VALID_OFF, 4)
        tester.nmt(NMT_START, node)
        time.sleep(limit(0.05))
        start, end = sync_cycles(tester, 10, drive.period)
        log = tester.frames(start, None, end)
        pattern = "".join("S" if m.arbitration_id == SYNC_ID else "T" for m in log
                          if m.arbitration_id in (SYNC_ID, cob & COB_ID_MASK))
        counts = [len(part) for part in pattern.split("S")[1:]]
        assert sum(counts) == 5 and all(c <= 1 for c in counts), (
            f"type 2: TPDO1 per SYNC {counts}, expected one every second SYNC (5 in 10)")
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
        tester.write_int(node, 0x1800, 1, cob | VALID_OFF, 4)
        tester.write_int(node, 0x1800, 2, trans, 1)
        tester.write_int(node, 0x1800, 1, cob, 4)


@clause(Clause.PDO_MAPPING)
def test_mapping_change_takes_effect(drive: DriveProbe) -> None:
    """TPDO1 remapped by SDO to statusword + error register: 3 bytes, the SDO values"""
    tester = drive.tester
    node = drive.node
    tester.nmt(NMT_PRE_OPERATIONAL, node)
    cob = tester.read_int(node, 0x1800, 1)
    count = tester.read_int(node, 0x1A00, 0)
    original = [tester.read_int(node, 0x1A00, s) for s in range(1, count + 1)]
    new = [0x6041_0010, 0x1001_0008]
    try:
        # CiA 301 procedure: disable the PDO, mapping count 0, the entries, the count, enable
        tester.write_int(node, 0x1800, 1, cob | VALID_OFF, 4)
        tester.write_int(node, 0x1A00, 0, 0, 1)
        for sub, word in enumerate(new, 1):
            tester.write_int(node, 0x1A00, sub, word, 4)
        tester.write_int(node, 0x1A00, 0, len(new), 1)
        tester.write_int(node, 0x1800, 1, cob & ~VALID_OFF, 4)
        statusword = tester.read_int(node, 0x6041)
        register = tester.read_int(node, 0x1001)
        tester.nmt(NMT_START, node)
        time.sleep(limit(0.05))
        start, end = sync_cycles(tester, 3, drive.period)
        got = tester.frames(start, tester.is_id(cob & COB_ID_MASK), end)
        assert len(got) == 3, f"{len(got)} TPDO1 for 3 SYNCs after the remapping"
        expected = statusword.to_bytes(2, "little") + bytes([register])
        assert all(bytes(m.data) == expected for m in got), (
            f"remapped TPDO1 {[frame_text(m) for m in got]}, expected {expected.hex().upper()} "
            "(0x6041 then 0x1001, as read by SDO)")
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
        tester.write_int(node, 0x1800, 1, cob | VALID_OFF, 4)
        tester.write_int(node, 0x1A00, 0, 0, 1)
        for sub, word in enumerate(original, 1):
            tester.write_int(node, 0x1A00, sub, word, 4)
        tester.write_int(node, 0x1A00, 0, len(original), 1)
        tester.write_int(node, 0x1800, 1, cob, 4)
