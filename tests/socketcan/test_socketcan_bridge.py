"""``hil bus bridge NAME --to socketcan:vcan0`` between an emulated bus (``hil bus serve``) and the
kernel's vcan0, with can-utils (``candump``, ``cansend``) and python-can as independent peers."""

from __future__ import annotations

import signal
import subprocess

import can
import pytest
from socketcan_support import CHANNEL, REQUIRED, Lines, cansend, fd_capable, limit, recv_all, recv_matching

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(600)]


def start_bridge(processes, name: str, to: str) -> Lines:  # type: ignore[no-untyped-def]
    proc = processes.hil("bus", "bridge", name, "--to", to, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    out = Lines(proc)
    out.expect(lambda line: line.startswith("bridging"), limit(20), "bridge up")
    return out


def stop_bridge(bridge: Lines) -> None:
    bridge.proc.send_signal(signal.SIGTERM)
    assert bridge.proc.wait(timeout=limit(5)) == 0, bridge.lines


def bus_frames(name: str) -> int:
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        return int(ctl.request("info")["frames"])


def test_frames_cross_the_bridge_once_each_way(processes, hil_bus, candump) -> None:  # type: ignore[no-untyped-def]
    dump = candump()
    name = hil_bus()
    bridge = start_bridge(processes, name, f"socketcan:{CHANNEL}")
    with can.Bus(interface="hil", channel=name) as hil_client, \
            can.Bus(interface="socketcan", channel=CHANNEL) as vcan_reader:
        # hil bus -> vcan0: python-can on the emulated bus; candump and a python-can reader on vcan0
        hil_client.send(can.Message(arbitration_id=0x1A0, data=bytes.fromhex("01020304"), is_extended_id=False))
        got = recv_matching(vcan_reader, lambda m: m.arbitration_id == 0x1A0, limit(10), "hil frame on vcan0")
        assert bytes(got.data) == bytes.fromhex("01020304") and not got.is_extended_id
        dump.expect("1A0#01020304", limit(10))
        # vcan0 -> hil bus: cansend, an independent program
        cansend("123#DEADBEEF")
        got = recv_matching(hil_client, lambda m: m.arbitration_id == 0x123, limit(10), "cansend frame on hil")
        assert bytes(got.data) == bytes.fromhex("DEADBEEF")
        # an extended frame the other way
        hil_client.send(can.Message(arbitration_id=0x18FF50E5, data=b"\xaa", is_extended_id=True))
        dump.expect("18FF50E5#AA", limit(10))
        # no echo loop: after a quiet spell each frame has crossed exactly once
        late_vcan = recv_all(vcan_reader, limit(0.1))
        late_hil = recv_all(hil_client, limit(0.1))
    assert [m.arbitration_id for m in late_vcan] == [0x123, 0x18FF50E5] or \
        [m.arbitration_id for m in late_vcan] == [0x18FF50E5, 0x123]  # the cansend frame, seen directly
    assert late_hil == []
    assert bus_frames(name) == 3  # 0x1A0 and 0x18FF50E5 from the client, 0x123 from the bridge: nothing doubled
    stop_bridge(bridge)
    assert [d.frame for d in dump.stop()] == ["1A0#01020304", "123#DEADBEEF", "18FF50E5#AA"]


def test_fd_frames_cross_the_bridge(processes, hil_bus, candump) -> None:  # type: ignore[no-untyped-def]
    if not fd_capable():
        if REQUIRED:
            pytest.fail(f"{CHANNEL} is not CAN FD capable (mtu 72), but tools/vcan-guest.sh makes it so")
        pytest.skip(f"{CHANNEL} is not CAN FD capable (mtu 72)")
    dump = candump()
    name = hil_bus()
    bridge = start_bridge(processes, name, f"socketcan:{CHANNEL},fd=true")
    with can.Bus(interface="hil", channel=name) as hil_client:
        hil_client.send(can.Message(arbitration_id=0x1B0, data=bytes(range(12)), is_fd=True, bitrate_switch=True,
                                    is_extended_id=False))
        # candump writes FD frames as ID##<flags nibble><data>: bit 0 is BRS (newer kernels add FDF, 4)
        seen = dump.expect(lambda f: f.startswith("1B0##"), limit(10)).frame
        assert int(seen[5], 16) & 1 and seen[6:] == bytes(range(12)).hex().upper(), seen
        cansend("1B1##1" + "55" * 20)
        got = recv_matching(hil_client, lambda m: m.arbitration_id == 0x1B1, limit(10), "FD cansend on hil")
        assert got.is_fd and got.bitrate_switch and bytes(got.data) == b"\x55" * 20
    stop_bridge(bridge)
    assert [d.can_id for d in dump.stop()] == [0x1B0, 0x1B1]
