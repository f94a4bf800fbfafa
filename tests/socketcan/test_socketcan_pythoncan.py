"""python-can's socketcan interface on a real kernel CAN stack, between two OS processes."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import can
import pytest
from socketcan_support import CHANNEL, REQUIRED, Lines, fd_capable, limit, recv_all, recv_matching

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]
PEER = str(Path(__file__).with_name("pycan_peer.py"))


def start_peer(processes, *args: str) -> Lines:  # type: ignore[no-untyped-def]
    proc = processes.python(PEER, CHANNEL, *args, stdout=subprocess.PIPE)
    out = Lines(proc)
    out.expect(lambda line: line == "READY", limit(20), "peer READY")
    return out


def test_frames_both_ways_between_two_processes(processes) -> None:  # type: ignore[no-untyped-def]
    peer = start_peer(processes, "echo", "2")
    sent = [can.Message(arbitration_id=0x123, data=bytes.fromhex("DEADBEEF"), is_extended_id=False),
            can.Message(arbitration_id=0x1ABCDE0, data=bytes(range(8)), is_extended_id=True)]
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for msg in sent:
            bus.send(msg)
            seen = json.loads(peer.expect(lambda line: line.startswith("{"), limit(10), "peer got the frame"))
            assert (seen["id"], seen["ext"], seen["fd"], seen["data"]) == (
                msg.arbitration_id, msg.is_extended_id, False, bytes(msg.data).hex())
            back = recv_matching(bus, lambda m, msg=msg: m.arbitration_id == msg.arbitration_id ^ 0x400, limit(10),
                                 "the peer's answer")
            assert back.is_extended_id == msg.is_extended_id
            assert bytes(back.data) == bytes(msg.data)[::-1]
        assert recv_all(bus, 0.2) == []  # nothing else, and our own frames do not come back
    assert peer.proc.wait(timeout=limit(5)) == 0


def test_fd_frames_between_two_processes(processes) -> None:  # type: ignore[no-untyped-def]
    if not fd_capable():
        if REQUIRED:
            pytest.fail(f"{CHANNEL} is not CAN FD capable (mtu 72), but tools/vcan-guest.sh makes it so")
        pytest.skip(f"{CHANNEL} is not CAN FD capable (mtu 72)")
    peer = start_peer(processes, "echo", "1", "fd")
    payload = bytes(range(64))
    with can.Bus(interface="socketcan", channel=CHANNEL, fd=True) as bus:
        bus.send(can.Message(arbitration_id=0x321, data=payload, is_fd=True, bitrate_switch=True,
                             is_extended_id=False))
        seen = json.loads(peer.expect(lambda line: line.startswith("{"), limit(10), "peer got the FD frame"))
        assert (seen["id"], seen["fd"], seen["brs"], seen["data"]) == (0x321, True, True, payload.hex())
        back = recv_matching(bus, lambda m: m.arbitration_id == 0x321 ^ 0x400, limit(10), "the FD answer")
        assert back.is_fd and back.bitrate_switch and bytes(back.data) == payload[::-1]
    assert peer.proc.wait(timeout=limit(5)) == 0


def test_kernel_filters_in_the_receiving_process(processes) -> None:  # type: ignore[no-untyped-def]
    peer = start_peer(processes, "filter")
    frames = [(0x110, False), (0x121, False), (0x12F, False), (0x130, False), (0x121, True),
              (0x18DA00F1, True), (0x18DA00F2, True), (0x7EE, False)]
    with can.Bus(interface="socketcan", channel=CHANNEL) as bus:
        for can_id, ext in frames:
            bus.send(can.Message(arbitration_id=can_id, is_extended_id=ext, data=b"\x01"))
    peer.expect(lambda line: line.startswith("{") and json.loads(line)["id"] == 0x7EE, limit(10), "end frame")
    got = [(d["id"], d["ext"]) for d in map(json.loads, filter(lambda s: s.startswith("{"), peer.lines))]
    assert got == [(0x121, False), (0x12F, False), (0x18DA00F1, True), (0x7EE, False)]
    assert peer.proc.wait(timeout=limit(5)) == 0
