"""A python-can peer process on a SocketCAN interface, for the lane's two-process checks.

    pycan_peer.py CHANNEL echo COUNT [fd]   answer COUNT frames: id ^ 0x400, data reversed, same FD flags
    pycan_peer.py CHANNEL filter            kernel filters 0x120/0x7F0 and extended 0x18DA00F1, until 0x7EE

It prints READY once its socket is bound, then one JSON line per frame it received.
"""

from __future__ import annotations

import json
import sys

import can

END_ID = 0x7EE


def describe(msg: can.Message) -> str:
    return json.dumps({"id": msg.arbitration_id, "ext": msg.is_extended_id, "fd": msg.is_fd,
                       "brs": msg.bitrate_switch, "data": bytes(msg.data).hex()})


def main() -> int:
    channel, role = sys.argv[1], sys.argv[2]
    if role == "echo":
        count, fd = int(sys.argv[3]), sys.argv[4:] == ["fd"]
        with can.Bus(interface="socketcan", channel=channel, fd=fd) as bus:
            print("READY", flush=True)
            for _ in range(count):
                msg = bus.recv(timeout=120)
                if msg is None:
                    return 1
                print(describe(msg), flush=True)
                bus.send(can.Message(arbitration_id=msg.arbitration_id ^ 0x400, is_extended_id=msg.is_extended_id,
                                     is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch, data=bytes(msg.data)[::-1]))
        return 0
    if role == "filter":
        filters = [{"can_id": 0x120, "can_mask": 0x7F0, "extended": False},
                   {"can_id": 0x18DA00F1, "can_mask": 0x1FFFFFFF, "extended": True},
                   {"can_id": END_ID, "can_mask": 0x7FF, "extended": False}]
        with can.Bus(interface="socketcan", channel=channel, can_filters=filters) as bus:
            print("READY", flush=True)
            while (msg := bus.recv(timeout=120)) is not None:
                print(describe(msg), flush=True)
                if msg.arbitration_id == END_ID:
                    return 0
        return 1
    raise SystemExit(f"unknown role {role}")


if __name__ == "__main__":
    sys.exit(main())
