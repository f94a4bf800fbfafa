"""NMT: boot-up, node control seen in the heartbeat state byte, the heartbeat producer's period."""

from __future__ import annotations

import itertools
import statistics
import time

import pytest

from hil.conformance.clauses import Clause, clause
from hil.conformance.probe import (
    HB_BOOT_UP,
    HB_OPERATIONAL,
    HB_PRE_OPERATIONAL,
    HB_STOPPED,
    HEARTBEAT_TIME,
    NMT_PRE_OPERATIONAL,
    NMT_RESET_COMMUNICATION,
    NMT_RESET_NODE,
    NMT_START,
    NMT_STOP,
    DriveProbe,
)
from hil.conformance.tester import CheckTimeout, frame_text, limit, tolerance

pytestmark = pytest.mark.hil_profile("drive")

NAMES = {HB_BOOT_UP: "boot-up", HB_STOPPED: "STOPPED", HB_OPERATIONAL: "OPERATIONAL",
         HB_PRE_OPERATIONAL: "PRE-OPERATIONAL"}

# (TX NMT command byte, RX heartbeat state byte): each row from the state the row before left
NMT_TABLE = [
    (NMT_START, HB_OPERATIONAL),
    (NMT_PRE_OPERATIONAL, HB_PRE_OPERATIONAL),
    (NMT_STOP, HB_STOPPED),
    (NMT_PRE_OPERATIONAL, HB_PRE_OPERATIONAL),
    (NMT_START, HB_OPERATIONAL),
    (NMT_STOP, HB_STOPPED),
    (NMT_START, HB_OPERATIONAL),
    (NMT_PRE_OPERATIONAL, HB_PRE_OPERATIONAL),
]


def heartbeat_wait(drive: DriveProbe) -> float:
    """How long to wait for the next heartbeat: three periods and 2 s (a loaded 2-core machine once held
    a drive's heartbeat 0.8 s). A wait limit only: the period itself is checked in test_heartbeat_period."""
    return limit(3 * drive.heartbeat_time() + 2.0)


def settled_state(drive: DriveProbe, since: int) -> int:
    """The state byte once it is stable: the first heartbeat after ``since`` may have left before the
    command was taken, so the state is the one the second heartbeat shows (and the third confirms)."""
    states = drive.tester.heartbeat_states(drive.node, 3, since, heartbeat_wait(drive))
    if states[1] != states[2]:
        raise AssertionError(f"node {drive.node}: heartbeat states after one command: {states}")
    return states[1]


@pytest.mark.parametrize("command", [NMT_RESET_NODE, NMT_RESET_COMMUNICATION], ids=["reset-node", "reset-comm"])
@clause(Clause.BOOT_UP)
def test_boot_up_after_reset(drive: DriveProbe, command: int) -> None:
    """boot-up frame after NMT reset node / reset communication, then PRE-OPERATIONAL heartbeats"""
    tester = drive.tester
    tester.nmt(NMT_START, drive.node)
    start = tester.mark()
    tester.nmt(command, drive.node)
    period = drive.heartbeat_time()
    # the first frame starting 00 (a heartbeat may leave before the node takes the command)
    pos, boot = tester.wait_for(lambda m: tester.is_heartbeat(drive.node)(m) and bytes(m.data[:1]) == b"\x00",
                                limit(3.0), start, "boot-up")
    # (RX, 0x700+id, [0x00]): exactly one data byte, zero
    assert (boot.dlc, bytes(boot.data)) == (1, b"\x00"), f"boot-up frame {frame_text(boot)}, expected 1 byte 00"
    states = tester.heartbeat_states(drive.node, 2, pos + 1, limit(2 * period + 0.5))
    assert states == [HB_PRE_OPERATIONAL] * 2, f"after boot-up the heartbeat shows {states}, expected 7F 7F"
    boots = tester.frames(start, lambda m: tester.is_heartbeat(drive.node)(m) and bytes(m.data) == b"\x00")
    assert len(boots) == 1, f"{len(boots)} boot-up frames for one reset: {[frame_text(b) for b in boots]}"


@clause(Clause.NMT_STATES)
def test_nmt_commands_change_the_heartbeat_state(drive: DriveProbe) -> None:
    """each NMT command (start, stop, pre-operational) shows in the heartbeat state byte"""
    tester = drive.tester
    results = []
    for command, expected in NMT_TABLE:
        start = tester.mark()
        tester.nmt(command, drive.node)
        results.append((command, expected, settled_state(drive, start)))
    wrong = [f"NMT {c:02X} -> {s:02X} ({NAMES.get(s, '?')}), expected {e:02X}" for c, e, s in results if s != e]
    assert not wrong, "; ".join(wrong)


@clause(Clause.NMT_ADDRESSING)
def test_nmt_broadcast_and_other_node(drive: DriveProbe) -> None:
    """node id 0 addresses every node; a command for another node id is ignored"""
    tester = drive.tester
    other = drive.node % 127 + 1
    start = tester.mark()
    tester.nmt(NMT_START, 0)
    assert (s := settled_state(drive, start)) == HB_OPERATIONAL, f"broadcast start: state {s:02X}"
    start = tester.mark()
    tester.nmt(NMT_STOP, other)
    assert (s := settled_state(drive, start)) == HB_OPERATIONAL, f"stop for node {other} changed node {drive.node}"
    start = tester.mark()
    tester.nmt(NMT_PRE_OPERATIONAL, 0)
    assert (s := settled_state(drive, start)) == HB_PRE_OPERATIONAL, f"broadcast pre-operational: state {s:02X}"


@clause(Clause.NMT_STOPPED)
def test_stopped_node_answers_no_sdo(drive: DriveProbe) -> None:
    """STOPPED: an SDO request gets no answer; after start it does"""
    tester = drive.tester
    start = tester.mark()
    tester.nmt(NMT_STOP, drive.node)
    assert settled_state(drive, start) == HB_STOPPED
    request = bytes([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
    with pytest.raises(CheckTimeout):
        reply = tester.sdo(drive.node, request, timeout=limit(0.3))
        raise AssertionError(f"node {drive.node} answered SDO in STOPPED: {reply.hex()}")
    tester.nmt(NMT_PRE_OPERATIONAL, drive.node)
    assert tester.sdo(drive.node, request, timeout=limit(1.0))[0] == 0x43


def heartbeat_intervals(drive: DriveProbe, count: int) -> list[float]:
    tester = drive.tester
    start = tester.mark()
    period = drive.heartbeat_time()
    position = start
    stamps = []
    for _ in range(count + 1):
        position, msg = tester.wait_for(tester.is_heartbeat(drive.node), limit(2 * period + 0.5), position,
                                        "heartbeat")
        position += 1
        stamps.append(float(msg.timestamp))
    return [b - a for a, b in itertools.pairwise(stamps)]


def check_period(intervals: list[float], period: float) -> None:
    mean = statistics.fmean(intervals)
    allowed = tolerance(max(0.002, 0.1 * period))
    assert abs(mean - period) <= allowed, (
        f"heartbeat period {mean * 1000:.1f} ms, 0x1017 says {period * 1000:.0f} ms (tolerance "
        f"{allowed * 1000:.1f} ms); intervals {[round(i * 1000, 1) for i in intervals]}")
    late = [i for i in intervals if i > period + tolerance(max(0.05, period))]  # a missed beat
    assert not late, f"heartbeat intervals far over {period * 1000:.0f} ms: {[round(i * 1000, 1) for i in late]}"


@clause(Clause.HEARTBEAT_PERIOD)
def test_heartbeat_period(drive: DriveProbe) -> None:
    """the heartbeat comes once per 0x1017 producer heartbeat time"""
    period = drive.heartbeat_time()
    assert period > 0, "0x1017 is 0: the node produces no heartbeat"
    check_period(heartbeat_intervals(drive, 10), period)


@clause(Clause.HEARTBEAT_TIME_OBJECT)
def test_heartbeat_time_written(drive: DriveProbe) -> None:
    """writing 0x1017 changes the period; 0 stops the heartbeat"""
    tester = drive.tester
    original = tester.read_int(drive.node, HEARTBEAT_TIME)
    try:
        tester.write_int(drive.node, HEARTBEAT_TIME, 0, 200, 2)
        drive.heartbeat_time(read=True)
        check_period(heartbeat_intervals(drive, 6)[1:], 0.200)
        tester.write_int(drive.node, HEARTBEAT_TIME, 0, 0, 2)
        time.sleep(limit(0.05))  # one that was on its way
        beats = tester.quiet(max(0.3, 3 * original / 1000.0), tester.is_heartbeat(drive.node))
        assert not beats, f"0x1017 = 0 but {len(beats)} heartbeats came"
    finally:
        tester.write_int(drive.node, HEARTBEAT_TIME, 0, original, 2)
        drive.heartbeat_time(read=True)
