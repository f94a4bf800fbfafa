"""Object dictionary (CCT group OD) and error control objects: the mandatory objects, heartbeat or
guarding offered, the error history 0x1003, store / restore 0x1010 / 0x1011, the heartbeat consumer
0x1016 and node guarding 0x100C / 0x100D. An optional object the EDS does not declare: skipped."""

from __future__ import annotations

import time

import canopen
import pytest

from hil.canopen.errors import AbortCode
from hil.canopen.protocol import CommObject
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import Code, Object, require, variable
from hil.conformance.probe import HB_OPERATIONAL, HB_PRE_OPERATIONAL, NMT_PRE_OPERATIONAL, DriveProbe
from hil.conformance.tester import EMCY_BASE, HEARTBEAT_BASE, CheckTimeout, SdoAborted, frame_text, limit

pytestmark = pytest.mark.hil_profile("drive")

MANDATORY = [(int(CommObject.DEVICE_TYPE), 0), (int(CommObject.ERROR_REGISTER), 0), (int(CommObject.IDENTITY), 1)]


@pytest.mark.parametrize(("index", "subindex"), MANDATORY, ids=[f"0x{i:04X}:{s:02X}" for i, s in MANDATORY])
@clause(Clause.OD_MANDATORY)
def test_mandatory_object(drive: DriveProbe, node_eds: canopen.ObjectDictionary, index: int, subindex: int) -> None:
    """a mandatory object: declared in the EDS and readable over SDO"""
    assert variable(node_eds, index, subindex) is not None, f"the EDS lacks the mandatory 0x{index:04X}:{subindex:02X}"
    drive.tester.upload(drive.node, index, subindex)


@clause(Clause.OD_ERROR_CONTROL)
def test_heartbeat_or_guarding(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """the device offers the heartbeat producer 0x1017 or node guarding 0x100C and 0x100D"""
    heartbeat = variable(node_eds, int(CommObject.HEARTBEAT_TIME)) is not None
    guarding = all(variable(node_eds, int(o)) is not None for o in (Object.GUARD_TIME, Object.LIFE_TIME_FACTOR))
    assert heartbeat or guarding, "the EDS declares neither 0x1017 nor 0x100C + 0x100D: no error control"
    if heartbeat:
        drive.tester.read_int(drive.node, int(CommObject.HEARTBEAT_TIME))


@clause(Clause.OD_ERROR_HISTORY)
def test_error_history(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """0x1003: sub 0 at most the declared entries; writing 0 clears it; writing 1 is refused 0x06090030"""
    require(node_eds, int(Object.ERROR_HISTORY), 0, "pre-defined error field")
    tester, index = drive.tester, int(Object.ERROR_HISTORY)
    count = tester.read_int(drive.node, index, 0)
    obj = node_eds[index]
    declared = max(getattr(obj, "subindices", {0: None}))
    assert count <= declared, f"0x1003:00 = {count}, the EDS declares {declared} entries"
    tester.write_int(drive.node, index, 0, 0, 1)
    assert tester.read_int(drive.node, index, 0) == 0, "0x1003:00 written 0 is not 0"
    with pytest.raises(SdoAborted) as refused:
        tester.write_int(drive.node, index, 0, 1, 1)
    assert refused.value.code == AbortCode.VALUE_RANGE, f"0x1003:00 = 1: abort 0x{refused.value.code:08X}"


@pytest.mark.parametrize(("index", "signature"), [(int(Object.STORE), int(Code.STORE_SIGNATURE)),
                                                  (int(Object.RESTORE), int(Code.RESTORE_SIGNATURE))],
                         ids=["store-0x1010", "restore-0x1011"])
@clause(Clause.OD_STORE_RESTORE)
def test_store_restore_signature(drive: DriveProbe, node_eds: canopen.ObjectDictionary, index: int,
                                 signature: int) -> None:
    """sub 1 (all parameters): a wrong signature refused with 0x08000020; the right one taken"""
    require(node_eds, index, 1, "store / restore parameters")
    with pytest.raises(SdoAborted) as refused:
        drive.tester.write_int(drive.node, index, 1, signature ^ 0x01010101, 4)
    assert refused.value.code == Code.CANNOT_STORE, f"wrong signature: abort 0x{refused.value.code:08X}"
    drive.tester.write_int(drive.node, index, 1, signature, 4)
    drive.reset()  # a restore takes effect at the next reset


@clause(Clause.HEARTBEAT_CONSUMER)
def test_heartbeat_consumer(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """0x1016:01 set to watch a node (200 ms); its heartbeats, then none: EMCY 0x8130"""
    require(node_eds, int(Object.CONSUMER_HEARTBEAT), 1, "consumer heartbeat time")
    tester, node = drive.tester, drive.node
    alive = {m.arbitration_id - HEARTBEAT_BASE for m in tester.frames(where=lambda m: HEARTBEAT_BASE < m.arbitration_id
                                                                       <= HEARTBEAT_BASE + 127)}
    watched = next(n for n in range(127, 0, -1) if n != node and n not in alive)  # a node no one else plays
    original = tester.read_int(node, int(Object.CONSUMER_HEARTBEAT), 1)
    tester.write_int(node, int(Object.CONSUMER_HEARTBEAT), 1, watched << 16 | 200, 4)
    try:
        for _ in range(5):
            tester.send(HEARTBEAT_BASE + watched, [HB_OPERATIONAL])
            time.sleep(0.05)
        start = tester.mark()
        _, msg = tester.wait_for(lambda m: tester.is_id(EMCY_BASE + node)(m) and
                                 int.from_bytes(bytes(m.data[:2]), "little") == Code.HEARTBEAT_CONSUMER,
                                 limit(1.0), start, "EMCY 0x8130 after the watched heartbeat stopped")
    finally:
        tester.write_int(node, int(Object.CONSUMER_HEARTBEAT), 1, original, 4)
        drive.reset()
    assert msg.data[2] & 0x11, f"EMCY {frame_text(msg)}: error register without the communication bit"


@clause(Clause.NODE_GUARDING)
def test_node_guarding(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """an RTR on 0x700+id: one byte, the state (7F) with bit 7 toggling between answers"""
    require(node_eds, int(Object.GUARD_TIME), 0, "guard time")
    tester = drive.tester
    tester.nmt(NMT_PRE_OPERATIONAL, drive.node)
    answers = []
    for _ in range(2):
        start = tester.mark()
        tester.send_remote(HEARTBEAT_BASE + drive.node, 1)
        try:
            _, msg = tester.wait_for(lambda m: m.arbitration_id == HEARTBEAT_BASE + drive.node and
                                     not m.is_remote_frame, limit(1.0), start, "the guarding answer")
        except CheckTimeout:
            raise AssertionError("no answer to the node guarding RTR") from None
        answers.append(msg.data[0])
    assert [a & 0x7F for a in answers] == [HB_PRE_OPERATIONAL] * 2, f"guarding answers {answers}"
    assert (answers[0] ^ answers[1]) & Code.GUARD_TOGGLE, f"toggle bit did not alternate: {answers}"
