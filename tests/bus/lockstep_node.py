"""A scripted timed node for the lock-step tests: ``python lockstep_node.py BUS ROLE NAME PERIODS``.

master: sends SYNC (0x080) every 1 ms for PERIODS periods, then a 0x7FF end marker.
echo:   answers each SYNC with 0x180+N carrying the SYNC count, after 'work' of one quantum.
"""

from __future__ import annotations

import sys

import can

from hil.bus import Periodic, timebase_for


def main() -> None:
    bus_name, role, name, periods = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    bus = can.Bus(interface="hil", channel=bus_name, timed=True, client_name=name)
    clock = timebase_for(bus)
    try:
        if role == "master":
            ticker = Periodic(clock, 0.001, start=0.0)
            for k in range(periods):
                ticker.wait()
                bus.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=k.to_bytes(2, "little")))
            ticker.wait()
            bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""))
        else:
            node = int(name[-1])
            while True:
                msg = clock.recv_until(clock.now() + 1.0)
                if msg is None or msg.arbitration_id == 0x7FF:
                    break
                if msg.arbitration_id == 0x080:
                    reply = can.Message(arbitration_id=0x180 + node, is_extended_id=False, data=bytes(msg.data))
                    bus.send(reply)
    finally:
        bus.shutdown()


if __name__ == "__main__":
    main()
