"""The drive keeps its bus's acceptance filter on what it listens to, and follows PDO remapping."""

from __future__ import annotations

import struct

import can

from hil.servo_drive import ServoDrive
from hil.servo_drive.link import InertiaLoad


def sdo_write(index: int, sub: int, value: int) -> bytes:
    return struct.pack("<BHBI", 0x23, index, sub, value)


def test_filters_follow_rpdo_cob_ids() -> None:
    with can.Bus(interface="virtual", channel="drive-filters") as bus, \
            can.Bus(interface="virtual", channel="drive-filters") as master:
        drive = ServoDrive(bus, node_id=3, link=InertiaLoad(3, 3e-4))
        drive.step()
        ids = {f["can_id"] for f in bus.filters or []}
        assert {0x000, 0x080, 0x603, 0x203, 0x303} <= ids
        assert 0x181 not in ids and 0x201 not in ids, "another node's traffic must not pass"
        # move RPDO1 to 0x2AB with the CiA 301 procedure: invalidate, then set the new COB-ID
        for request in (sdo_write(0x1400, 1, 0x80000203), sdo_write(0x1400, 1, 0x2AB)):
            master.send(can.Message(arbitration_id=0x603, is_extended_id=False, data=request))
            for _ in range(10):
                drive.step()
                reply = master.recv(timeout=0.05)
                if reply is not None and reply.arbitration_id == 0x583:  # (the boot-up frame comes first)
                    assert reply.data[0] == 0x60, f"SDO refused: {bytes(reply.data).hex()}"
                    break
            else:
                raise AssertionError("no SDO answer")
        ids = {f["can_id"] for f in bus.filters or []}
        assert 0x2AB in ids and 0x203 not in ids
