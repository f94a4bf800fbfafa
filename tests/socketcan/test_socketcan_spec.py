"""The project's one bus option, ``--can socketcan:vcan0``, opens the kernel's SocketCAN through
:func:`hil.bus.open_bus`, with its ``,key=value`` options reaching python-can."""

from __future__ import annotations

import can
import pytest
from can.interfaces.socketcan import SocketcanBus
from socketcan_support import CHANNEL, REQUIRED, fd_capable, limit, recv_all, recv_matching

from hil.bus import open_bus

pytestmark = [pytest.mark.socketcan, pytest.mark.timeout(300)]


def test_open_bus_is_python_cans_socketcan_bus() -> None:
    with open_bus(f"socketcan:{CHANNEL}") as ours, can.Bus(interface="socketcan", channel=CHANNEL) as theirs:
        assert isinstance(ours, SocketcanBus)
        assert ours.channel == CHANNEL
        ours.send(can.Message(arbitration_id=0x2A1, data=b"hil", is_extended_id=False))
        got = recv_matching(theirs, lambda m: m.arbitration_id == 0x2A1, limit(5), "frame from open_bus")
        assert bytes(got.data) == b"hil" and not got.is_extended_id
        theirs.send(can.Message(arbitration_id=0x1F2E3D4C, data=b"\xff" * 8, is_extended_id=True))
        got = recv_matching(ours, lambda m: m.arbitration_id == 0x1F2E3D4C, limit(5), "frame to open_bus")
        assert got.is_extended_id and bytes(got.data) == b"\xff" * 8
        assert got.channel == CHANNEL


def test_own_frames_do_not_come_back_unless_asked() -> None:
    """The bridge relies on this (a frame crosses once); receive_own_messages=true turns it on."""
    with open_bus(f"socketcan:{CHANNEL}") as plain, open_bus(f"socketcan:{CHANNEL},receive_own_messages=true") as own:
        plain.send(can.Message(arbitration_id=0x2B1, data=b"\x01", is_extended_id=False))
        own.send(can.Message(arbitration_id=0x2B2, data=b"\x02", is_extended_id=False))
        seen_by_own = [m.arbitration_id for m in recv_all(own, 0.5)]
        seen_by_plain = [m.arbitration_id for m in recv_all(plain, 0.5)]
    assert sorted(seen_by_own) == [0x2B1, 0x2B2]
    assert seen_by_plain == [0x2B2]


def test_fd_option_reaches_the_socket() -> None:
    if not fd_capable():
        if REQUIRED:
            pytest.fail(f"{CHANNEL} is not CAN FD capable (mtu 72), but tools/vcan-guest.sh makes it so")
        pytest.skip(f"{CHANNEL} is not CAN FD capable (mtu 72)")
    fd_frame = can.Message(arbitration_id=0x2C1, data=bytes(range(48)), is_fd=True, is_extended_id=False)
    with open_bus(f"socketcan:{CHANNEL},fd=true") as fd, open_bus(f"socketcan:{CHANNEL}") as classic, \
            can.Bus(interface="socketcan", channel=CHANNEL, fd=True) as peer:
        fd.send(fd_frame)
        got = recv_matching(peer, lambda m: m.arbitration_id == 0x2C1, limit(5), "FD frame from open_bus")
        assert got.is_fd and bytes(got.data) == bytes(range(48))
        with pytest.raises(can.CanOperationError):  # a classic socket cannot carry it: the kernel refuses
            classic.send(fd_frame)
        assert recv_all(classic, 0.3) == []  # and never hands FD frames to a classic socket


def test_a_missing_interface_is_an_error() -> None:
    with pytest.raises(OSError, match="No such device"):
        open_bus("socketcan:nosuchcan9")
