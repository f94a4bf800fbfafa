"""CiA 301/402 supervision of the drive, in bus time on a DriveNode: RPDO1's deadline monitoring
(0x1400:5, armed by the first RPDO received in OPERATIONAL, never by an SDO-only master), the heartbeat
consumer (0x1016) and the abort connection option code (0x6007: 0 none, 1 fault, 2 disable voltage,
3 quick stop) on a lost heartbeat and on NMT STOPPED; an SDO-only master without SYNC holds the drive
enabled and moves it (the drive's own clock)."""

from __future__ import annotations

import struct

import pytest
from drive_support import Wire

from hil.canopen.supervision import consumer_word
from hil.servo_drive.alarms import Alarm, TimeoutCause
from hil.servo_drive.objects import COMMAND_DEADLINE, Mode

EMCY = 0x081
STATE_MASK = 0x6F
ENABLED, SWITCH_ON_DISABLED, QUICK_STOP, FAULT = 0x27, 0x40, 0x07, 0x08
CARD = 5  # the node whose heartbeat the drive consumes


def enable(wire: Wire, operational: bool = True) -> None:
    if operational:
        wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)
    assert wire.statusword() & STATE_MASK == ENABLED


def state(wire: Wire) -> int:
    word = wire.statusword()
    return word & (0x4F if word & 0x4F in (SWITCH_ON_DISABLED, FAULT) else STATE_MASK)


def emcys(frames: list) -> list[bytes]:  # type: ignore[type-arg]
    return [bytes(m.data) for m in frames if m.arbitration_id == EMCY]


def run(wire: Wire, syncs: int) -> list:  # type: ignore[type-arg]
    """``syncs`` SYNC periods; every frame the node sent meanwhile (from SYNCs and timer polls)."""
    start = len(wire.sent)
    wire.sync(syncs)
    return wire.sent[start:]


def rpdo1(wire: Wire, code: int = 0) -> None:
    wire.frame(0x201, struct.pack("<h", code))


def test_rpdo1_deadline_is_set_by_default() -> None:
    assert Wire().read(0x1400, 5)[4:6] == COMMAND_DEADLINE.to_bytes(2, "little")


def test_the_first_rpdo_arms_the_deadline_and_its_absence_faults() -> None:
    wire = Wire()
    enable(wire)
    for _ in range(10):
        rpdo1(wire)
        wire.sync()
    frames = run(wire, COMMAND_DEADLINE - 2)  # 49 ms after the last RPDO1 (one SYNC followed it): within
    assert emcys(frames) == [] and state(wire) == ENABLED
    frames = run(wire, 2)
    # 0x8250 RPDO timeout, register generic|communication, alarm 5, detail 1 = no command
    assert emcys(frames) == [bytes([0x50, 0x82, 0x11, Alarm.COMMAND_TIMEOUT.number, TimeoutCause.NO_COMMAND, 0, 0, 0])]
    run(wire, 300)
    assert state(wire) == FAULT


def test_an_sdo_only_master_never_arms_the_deadline() -> None:
    wire = Wire()
    enable(wire)
    frames = run(wire, 2000)  # 2 s of SYNC, commands by SDO only
    assert wire.write(0x2100, 0, struct.pack("<h", 10))[0] == 0x60  # a small current: no over-speed in 2 s
    frames += run(wire, 2000)
    assert emcys(frames) == [] and state(wire) == ENABLED


def test_leaving_operational_disarms_the_deadline() -> None:
    wire = Wire()
    enable(wire)
    rpdo1(wire)
    wire.nmt(0x80)  # pre-operational: no RPDO can come, none is missed
    frames = run(wire, 500)
    assert emcys(frames) == [] and state(wire) == ENABLED
    wire.nmt(0x01)  # back in OPERATIONAL: not armed until the next RPDO
    frames = run(wire, 500)
    assert emcys(frames) == [] and state(wire) == ENABLED


def test_deadline_zero_is_off() -> None:
    wire = Wire(params={(0x1400, 5): 0})
    enable(wire)
    rpdo1(wire)
    frames = run(wire, 500)
    assert emcys(frames) == [] and state(wire) == ENABLED


def test_sdo_only_in_pre_operational_without_sync_holds_the_drive_and_moves_it() -> None:
    wire = Wire()
    assert wire.write(0x6060, 0, struct.pack("<b", Mode.PROFILE_VELOCITY))[0] == 0x60
    enable(wire, operational=False)  # PRE-OPERATIONAL, SDO only, no SYNC ever
    assert wire.write(0x60FF, 0, struct.pack("<i", 600))[0] == 0x60
    node = wire.node
    for _ in range(5000):  # 5 s of the drive's own clock (0x1006)
        deadline = node.next_deadline()
        assert deadline is not None and deadline <= wire.now + node._dt + 1e-9
        wire.now = deadline
        node.poll(wire.now)
    assert state(wire) == ENABLED
    velocity = struct.unpack("<i", wire.read(0x606C)[4:8])[0]
    assert abs(velocity - 600) <= 20
    assert wire.statusword() & 0x0400


def test_heartbeat_consumer_entry_per_node() -> None:
    wire = Wire()
    assert wire.write(0x1016, 1, consumer_word(CARD, 100).to_bytes(4, "little"))[0] == 0x60
    reply = wire.write(0x1016, 2, consumer_word(CARD, 200).to_bytes(4, "little"))
    assert reply[0] == 0x80 and reply[4:8] == (0x06040043).to_bytes(4, "little")
    assert wire.write(0x1016, 2, consumer_word(CARD + 1, 200).to_bytes(4, "little"))[0] == 0x60
    assert 0x700 + CARD in wire.node.accepted_ids() and 0x700 + CARD + 1 in wire.node.accepted_ids()


def consuming(option: int) -> Wire:
    wire = Wire(params={(0x1016, 1): consumer_word(CARD, 100), (0x6007, 0): option})
    enable(wire)
    return wire


def test_heartbeat_consumer_is_armed_by_the_first_heartbeat() -> None:
    wire = consuming(1)
    frames = run(wire, 1000)  # the card never sent a heartbeat: nothing to miss
    assert emcys(frames) == [] and state(wire) == ENABLED
    for _ in range(5):
        wire.frame(0x700 + CARD, [0x05])
        frames = run(wire, 90)
    assert emcys(frames) == [] and state(wire) == ENABLED
    frames = run(wire, 11)  # 101 ms after the last one
    assert emcys(frames) == [
        bytes([0x30, 0x81, 0x11, CARD, 0, 0, 0, 0]),  # the heartbeat event (CiA 301): 0x8130, the lost node
        bytes([0x50, 0x82, 0x11, Alarm.COMMAND_TIMEOUT.number, TimeoutCause.CONNECTION_LOST, 0, 0, 0]),  # 0x6007 = 1
    ]


def test_heartbeat_event_when_disabled_and_its_end() -> None:
    wire = Wire(params={(0x1016, 1): consumer_word(CARD, 100)})
    wire.frame(0x700 + CARD, [0x7F])
    frames = run(wire, 101)
    assert emcys(frames) == [bytes([0x30, 0x81, 0x11, CARD, 0, 0, 0, 0])]
    assert state(wire) == SWITCH_ON_DISABLED  # no reaction with the power stage off
    assert wire.read(0x1001)[4] == 0x11
    assert emcys(wire.frame(0x700 + CARD, [0x7F])) == [bytes(8)]  # back: the error reset EMCY
    assert wire.read(0x1001)[4] == 0


@pytest.mark.parametrize("option, end", [(0, ENABLED), (1, FAULT), (2, SWITCH_ON_DISABLED), (3, QUICK_STOP)])
def test_lost_heartbeat_runs_the_abort_connection_option(option: int, end: int) -> None:
    wire = consuming(option)
    wire.frame(0x700 + CARD, [0x05])
    run(wire, 120)
    run(wire, 300)  # the fault reaction or the quick stop ramp ends
    assert state(wire) == end


@pytest.mark.parametrize("option, end", [(0, ENABLED), (1, FAULT), (2, SWITCH_ON_DISABLED), (3, QUICK_STOP)])
def test_nmt_stopped_runs_the_abort_connection_option(option: int, end: int) -> None:
    wire = Wire(params={(0x6007, 0): option})
    enable(wire)
    frames = wire.nmt(0x02)
    frames += run(wire, 300)
    assert emcys(frames) == []  # STOPPED: no EMCY
    wire.nmt(0x80)  # pre-operational again, to read the state by SDO
    assert state(wire) == end


def test_the_0x200a_rule_is_off_by_default_and_still_available() -> None:
    wire = Wire()
    enable(wire)
    assert emcys(run(wire, 200)) == []
    wire = Wire(params={(0x200A, 0): 10})
    enable(wire)
    frames = run(wire, 11)
    assert emcys(frames)[-1][3:5] == bytes([Alarm.COMMAND_TIMEOUT.number, TimeoutCause.NO_COMMAND])
