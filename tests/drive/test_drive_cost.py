"""The drive's per-SYNC cost in Python calls (deterministic, whatever the machine's load), and the
change test of type-255 TPDOs that keeps that cost low staying exact.

The steady state of a system's drive, in process: servo on, the card's RPDO1 (D/A code) then SYNC,
then the timers (``poll``) and the next wait's deadline (``next_deadline``), as ServoDrive.step runs
them. Python function calls and C calls are counted with ``sys.setprofile``.
"""

from __future__ import annotations

import struct
import sys
from types import FrameType

import can
from drive_support import Wire

from hil.canopen.node import CanopenSlave
from hil.canopen.od import Access, DataType, ObjectDictionary, var
from hil.canopen.pdo import COB_ID_INVALID, EVENT_PROFILE, TPDO_COMM, TPDO_MAP
from hil.canopen.protocol import NmtCommand, State
from hil.servo_drive.link import InertiaLoad
from hil.servo_drive.objects import DRIVE_OD, Mode

SAMPLES = 200
#: calls per sample (Python + C): 50.2 when this test was written, 81.3 before the cut of 509cf67
MAX_CALLS_PER_SAMPLE = 55


def _enabled() -> Wire:
    wire = Wire(link=InertiaLoad(1, 3e-4), params={(0x200A, 0): 0})
    assert wire.write(0x6060, 0, struct.pack("<b", Mode.ANALOG_CURRENT))[0] == 0x60
    wire.nmt(NmtCommand.START)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)
    assert wire.statusword() & 0x6F == 0x27
    return wire


def test_a_sync_makes_few_calls() -> None:
    wire = _enabled()
    node = wire.node
    rpdo = can.Message(arbitration_id=0x201, data=struct.pack("<h", 0), is_extended_id=False)  # holding
    sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
    calls = 0

    def count(frame: FrameType, event: str, arg: object) -> None:
        nonlocal calls
        if event in ("call", "c_call"):
            calls += 1

    frames: list[can.Message] = []
    node._send = frames.append  # the node's cost only: no copy per frame (one C call)
    sent = 0
    for k in range(2 * SAMPLES):
        if k == SAMPLES:  # the first half settles the loops and the event TPDOs
            calls, sent = 0, len(frames)
        wire.now += node._dt
        sys.setprofile(count)
        try:
            node.handle(rpdo, wire.now)
            node.handle(sync, wire.now)
            node.poll(wire.now)
            node.next_deadline()
        finally:
            sys.setprofile(None)
    per_sample = calls / SAMPLES
    print(f"\n{per_sample:.1f} calls per sample")
    assert node.counters.internal_errors == 0
    assert node.state is State.OPERATION_ENABLED  # servo on throughout: the system's steady state
    assert len(frames) - sent >= SAMPLES  # TPDO1 every SYNC: the path measured is the real one
    assert per_sample <= MAX_CALLS_PER_SAMPLE, f"{per_sample:.1f} calls per sample, at most {MAX_CALLS_PER_SAMPLE}"


REAL = 0x2FF1  # a REAL32 mapped into an event-driven TPDO: 0.0 and -0.0 are equal and pack differently


def _float_node() -> tuple[CanopenSlave, list[tuple[int, bytes]]]:
    od = ObjectDictionary.build("cost-test", [*DRIVE_OD.objects.values(),
                                              var(REAL, "Real", DataType.REAL32, Access.RW, 0.0, pdo=True)])
    sent: list[tuple[int, bytes]] = []  # (COB-ID, data) as sent: a TPDO's frame is reused
    node = CanopenSlave(od, 1, lambda msg: sent.append((msg.arbitration_id, bytes(msg.data))))
    node.start(0.0)
    comm, mapping = TPDO_COMM + 1, TPDO_MAP + 1  # TPDO2
    cob = node.store.get_int(comm, 1)
    for key, value in (((comm, 1), cob | COB_ID_INVALID), ((mapping, 0), 0), ((mapping, 1), REAL << 16 | 32),
                       ((mapping, 0), 1), ((comm, 2), EVENT_PROFILE), ((comm, 3), 0), ((comm, 5), 0),
                       ((comm, 1), cob & ~COB_ID_INVALID)):
        node.write(od.entry(*key), value)
    node.handle(can.Message(arbitration_id=0, data=bytes([NmtCommand.START, 1]), is_extended_id=False), 0.0)
    return node, sent


def test_an_event_tpdo_of_a_real_goes_out_when_only_the_sign_of_zero_changes() -> None:
    node, sent = _float_node()
    cob = node.tpdos[1].cob_id
    node.poll(0.001)
    assert [data for c, data in sent if c == cob] == [struct.pack("<f", 0.0)]  # on entering OPERATIONAL
    node.poll(0.002)  # unchanged: nothing
    node.store[(REAL, 0)] = -0.0
    node.poll(0.003)
    node.poll(0.004)
    node.store[(REAL, 0)] = 1.5
    node.poll(0.005)
    assert [data for c, data in sent if c == cob] == [struct.pack("<f", v) for v in (0.0, -0.0, 1.5)]


def test_an_event_tpdo_of_integers_goes_out_on_each_change_and_only_then() -> None:
    wire = _enabled()
    node = wire.node
    cob = node.tpdos[1].cob_id  # TPDO2: statusword and modes display, type 255, inhibit time 10 ms
    inhibit = node.tpdos[1].inhibit_time * 100e-6
    assert 0 < inhibit < 0.05 < node.tpdos[1].event_timer / 1000.0
    sent: list[int] = []  # the statusword of each TPDO2, as sent (its frame is reused)
    collect = node._send

    def send(msg: can.Message) -> None:
        if msg.arbitration_id == cob:
            sent.append(int.from_bytes(msg.data[:2], "little"))
        collect(msg)

    node._send = send
    start = wire.now + 1.0
    node.poll(start)  # what was due goes now (the event timer); its 100 ms and the inhibit time restart
    before = len(sent)
    for dt in (0.001, inhibit + 0.001, inhibit + 0.002):
        node.poll(start + dt)
    assert len(sent) == before  # the statusword did not change: nothing
    wire.now = start + inhibit + 0.003
    wire.controlword(0x07)  # disable operation: a change past the inhibit time, sent at once
    assert [w & 0x6F for w in sent[before:]] == [State.SWITCHED_ON.value]
    wire.now += 0.001
    wire.controlword(0x0F)  # and back within the inhibit time: sent when it ends, not before
    node.poll(wire.now)
    assert len(sent) == before + 1
    node.poll(start + 2 * inhibit + 0.003)
    assert [w & 0x6F for w in sent[before:]] == [State.SWITCHED_ON.value, State.OPERATION_ENABLED.value]
