"""PDO configuration rules (CCT group PDO), on TPDO1 and the controlword's RPDO as the node declares
them (0x1800 / 0x1A00 read by SDO, the RPDO's layout from the DBC): the COB-ID valid bit, mapping
changes only while invalid and with sub 0 = 0, the mapping abort codes, the transmission types, the
event timer, RPDO length errors with their EMCY. Each case restores what it changed (NMT reset node)."""

from __future__ import annotations

import itertools
import statistics
import time
from collections.abc import Iterator

import canopen
import pytest

from hil.canopen.errors import AbortCode
from hil.canopen.pdo import COB_ID_INVALID, EVENT_TYPES, MAX_BITS, SYNCHRONOUS_MAX
from hil.canopen.protocol import COB_ID_MASK
from hil.conformance.checks.test_pdo import sync_cycles
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import Object, require, size_of, variables
from hil.conformance.probe import NMT_PRE_OPERATIONAL, NMT_START, DriveProbe
from hil.conformance.tester import EMCY_BASE, SdoAborted, Tester, frame_text, limit, tolerance
from hil.servo_drive.alarms import ErrorCode

pytestmark = pytest.mark.hil_profile("drive")

COMM, MAP = int(Object.TPDO_COMM), int(Object.TPDO_MAP)
RESERVED_TYPES = (SYNCHRONOUS_MAX + 1, 251)  # 241-251 reserved (CiA 301 Table 71)
TAKEN_TYPES = (0, 1, SYNCHRONOUS_MAX, *EVENT_TYPES)


@pytest.fixture
def pre_operational(drive: DriveProbe) -> Iterator[DriveProbe]:
    """PRE-OPERATIONAL (PDO parameters are written there); NMT reset node afterwards restores them."""
    drive.tester.nmt(NMT_PRE_OPERATIONAL, drive.node)
    time.sleep(limit(0.05))
    try:
        yield drive
    finally:
        drive.reset()


def refused(tester: Tester, node: int, index: int, subindex: int, value: int, size: int) -> int | None:
    """The abort code of the write, None when it was taken."""
    try:
        tester.write_int(node, index, subindex, value, size)
    except SdoAborted as exc:
        return exc.code
    return None


@clause(Clause.PDO_COB_ID_VALID)
def test_invalid_tpdo_not_sent(pre_operational: DriveProbe) -> None:
    """TPDO1 with COB-ID bit 31 set: no TPDO1 after SYNC in OPERATIONAL"""
    drive, tester = pre_operational, pre_operational.tester
    cob = tester.read_int(drive.node, COMM, 1)
    tester.write_int(drive.node, COMM, 1, cob | COB_ID_INVALID, 4)
    tester.nmt(NMT_START, drive.node)
    time.sleep(limit(0.05))
    start, end = sync_cycles(tester, 5, drive.period)
    got = tester.frames(start, tester.is_id(cob & COB_ID_MASK), end)
    assert not got, f"TPDO1 sent while invalid: {[frame_text(m) for m in got[:3]]}"


@clause(Clause.PDO_COB_ID_VALID)
def test_cob_id_change_only_while_invalid(pre_operational: DriveProbe) -> None:
    """a new COB-ID for the valid TPDO1 is refused; with bit 31 set first it is taken"""
    drive, tester = pre_operational, pre_operational.tester
    cob = tester.read_int(drive.node, COMM, 1)
    other = (cob & COB_ID_MASK) ^ 0x40  # another identifier of the same function code range
    code = refused(tester, drive.node, COMM, 1, other, 4)
    assert code is not None, f"0x1800:01 changed from 0x{cob:X} to 0x{other:X} while valid"
    tester.write_int(drive.node, COMM, 1, cob | COB_ID_INVALID, 4)
    tester.write_int(drive.node, COMM, 1, other | COB_ID_INVALID, 4)
    assert tester.read_int(drive.node, COMM, 1) == other | COB_ID_INVALID


def _mappable_32(eds: canopen.ObjectDictionary) -> int:
    """A mapping entry (index << 16 | sub << 8 | bits) of a readable, mappable 32-bit object."""
    for index in sorted(eds):
        for var in variables(eds, index):
            if var.pdo_mappable and "r" in var.access_type and size_of(var) == 4:
                return var.index << 16 | var.subindex << 8 | 32
    pytest.skip("the EDS declares no readable, mappable 32-bit object")


def _unmappable(eds: canopen.ObjectDictionary) -> int:
    for index in sorted(eds):
        for var in variables(eds, index):
            size = size_of(var)
            if not var.pdo_mappable and size and "r" in var.access_type:
                return var.index << 16 | var.subindex << 8 | 8 * size
    pytest.skip("every object of the EDS is mappable")


MAPPING_CASES = ["while-valid", "count-not-zero", "no-object", "not-mappable", "over-64-bits"]


@pytest.mark.parametrize("case", MAPPING_CASES)
@clause(Clause.PDO_MAPPING_RULES)
def test_mapping_rule(pre_operational: DriveProbe, node_eds: canopen.ObjectDictionary, case: str) -> None:
    """a TPDO1 mapping write the CiA 301 procedure forbids is aborted (with its code, where one is defined)"""
    tester, node = pre_operational.tester, pre_operational.node
    require(node_eds, MAP, 1, "TPDO1 mapping")
    cob = tester.read_int(node, COMM, 1)
    entry = _mappable_32(node_eds)
    if case == "while-valid":
        assert not cob & COB_ID_INVALID, "TPDO1 is not valid after reset node: nothing to test"
        code = refused(tester, node, MAP, 1, entry, 4)
        assert code is not None, "TPDO1 mapping changed while the PDO is valid"
        return
    tester.write_int(node, COMM, 1, cob | COB_ID_INVALID, 4)
    if case == "count-not-zero":
        assert tester.read_int(node, MAP, 0) > 0, "TPDO1 maps nothing: nothing to test"
        code = refused(tester, node, MAP, 1, entry, 4)
        assert code is not None, "TPDO1 mapping entry changed while 0x1A00:00 is not 0"
        return
    tester.write_int(node, MAP, 0, 0, 1)
    if case == "no-object":
        missing = next(i for i in range(0x6000, 0x10000) if i not in node_eds)
        code = refused(tester, node, MAP, 1, missing << 16 | 0x0020, 4)
        wanted = {AbortCode.NO_OBJECT, AbortCode.NOT_MAPPABLE}
    elif case == "not-mappable":
        code = refused(tester, node, MAP, 1, _unmappable(node_eds), 4)
        wanted = {AbortCode.NOT_MAPPABLE}
    else:
        for sub in range(1, MAX_BITS // 32 + 2):
            tester.write_int(node, MAP, sub, entry, 4)
        code = refused(tester, node, MAP, 0, MAX_BITS // 32 + 1, 1)
        wanted = {AbortCode.PDO_LENGTH}
    codes = " or ".join(f"0x{c:08X}" for c in sorted(wanted))
    assert code is not None, f"{case}: the mapping was taken, expected abort {codes}"
    assert code in wanted, f"{case}: abort 0x{code:08X}, expected {codes}"


TYPES = [(t, True) for t in TAKEN_TYPES] + [(t, False) for t in RESERVED_TYPES]


@pytest.mark.parametrize(("trans_type", "taken"), TYPES, ids=[f"type-{t}" for t, _ in TYPES])
@clause(Clause.PDO_TRANSMISSION_TYPES)
def test_transmission_type(pre_operational: DriveProbe, trans_type: int, taken: bool) -> None:
    """0x1800:02 written: 0, 1, 240, 254, 255 taken and read back; reserved 241, 251 refused 0x06090030"""
    drive, tester = pre_operational, pre_operational.tester
    code = refused(tester, drive.node, COMM, 2, trans_type, 1)
    if taken:
        assert code is None, f"transmission type {trans_type} refused with 0x{code:08X}"
        assert tester.read_int(drive.node, COMM, 2) == trans_type
    else:
        assert code == AbortCode.VALUE_RANGE, (
            f"reserved transmission type {trans_type}: {'taken' if code is None else f'abort 0x{code:08X}'}, "
            "expected abort 0x06090030")


@clause(Clause.PDO_EVENT_TIMER)
def test_event_timer(drive: DriveProbe) -> None:
    """the first valid TPDO of type 254/255 with an event timer, at standstill in OPERATIONAL: once per event time"""
    tester, node = drive.tester, drive.node
    found = None
    for n in range(4):
        try:
            cob = tester.read_int(node, COMM + n, 1)
            trans, timer = tester.read_int(node, COMM + n, 2), tester.read_int(node, COMM + n, 5)
        except SdoAborted:
            continue
        if not cob & COB_ID_INVALID and trans in EVENT_TYPES and timer:
            found = (n + 1, cob & COB_ID_MASK, timer / 1000.0)
            break
    if found is None:
        pytest.skip("no valid event-driven TPDO with an event timer (0x1800..0x1803 sub 5)")
    number, cob, period = found
    tester.nmt(NMT_START, node)
    try:
        frames = tester.collect(max(1.0, 12 * period), tester.is_id(cob))
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
    stamps = [float(m.timestamp) for m in frames[1:]]  # the first goes out on entering OPERATIONAL
    assert len(stamps) >= 4, f"{len(frames)} TPDO{number} in {max(1.0, 12 * period):.1f} s (event time {period} s)"
    mean = statistics.fmean(b - a for a, b in itertools.pairwise(stamps))
    assert abs(mean - period) <= tolerance(max(0.2 * period, 0.005)), (
        f"TPDO{number} every {mean * 1000:.1f} ms, the event timer says {period * 1000:.0f} ms")


@pytest.mark.parametrize(("delta", "code"), [(-1, ErrorCode.PDO_LENGTH), (1, ErrorCode.PDO_LENGTH_EXCEEDED)],
                         ids=["shorter", "longer"])
@clause(Clause.PDO_RPDO_LENGTH)
def test_rpdo_length_error(drive: DriveProbe, delta: int, code: int) -> None:
    """the controlword's RPDO one byte short / long (controlword 6): EMCY 0x8210 / 0x8220; a short one is
    not processed"""
    tester, node = drive.tester, drive.node
    kind = drive.control_kind
    data = drive.encode(kind, Controlword=6)
    sent = data[:-1] if delta < 0 else data + b"\0"
    before = tester.read_int(node, int(Object.CONTROLWORD))
    tester.nmt(NMT_START, node)
    try:
        time.sleep(limit(0.05))
        start = tester.mark()
        tester.send(drive.cob(kind), sent)
        tester.sync()
        _, msg = tester.wait_for(tester.is_id(EMCY_BASE + node), limit(1.0), start,
                                 f"EMCY for a {len(sent)}-byte {kind} ({len(data)} mapped)")
        after = tester.read_int(node, int(Object.CONTROLWORD))
    finally:
        tester.nmt(NMT_PRE_OPERATIONAL, node)
        drive.reset()
    got = int.from_bytes(bytes(msg.data[:2]), "little")
    assert got == code, f"EMCY {frame_text(msg)}: code 0x{got:04X}, expected 0x{code:04X}"
    if delta < 0:
        assert after == before, f"a short {kind} was processed: 0x6040 0x{before:04X} -> 0x{after:04X}"
