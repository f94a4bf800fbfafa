"""A scripted timed CANopen master for the drive's lock-step test:

    python lockstep_master.py BUS PERIODS

Waits for the drive's boot-up (node 1), starts it, then every 1 ms sends SYNC and RPDO1
(RPDO2, the controlword: shutdown, switch on, enable operation; RPDO1, a D/A code ramp) and prints every TPDO
and EMCY frame the drive sends as ``bus-time id data`` lines.
"""

from __future__ import annotations

import sys

import can

from hil.bus import Periodic, timebase_for


def main() -> None:
    bus_name, periods = sys.argv[1], int(sys.argv[2])
    bus = can.Bus(interface="hil", channel=bus_name, timed=True, client_name="master")
    clock = timebase_for(bus)
    lines: list[str] = []

    def record(msg: can.Message) -> None:
        if msg.arbitration_id in (0x081, 0x181, 0x281, 0x381):
            lines.append(f"{clock.now():.6f} {msg.arbitration_id:03X} {bytes(msg.data).hex()}")

    try:
        deadline = clock.now() + 10.0  # bus time: heartbeats alone must not keep it waiting
        while True:
            msg = clock.recv_until(deadline)
            if msg is None:
                raise SystemExit("no boot-up from the drive within 10 s of bus time")
            if msg.arbitration_id == 0x701 and bytes(msg.data) == b"\x00":
                break
        bus.send(can.Message(arbitration_id=0x000, data=[0x01, 0x01], is_extended_id=False))
        ticker = Periodic(clock, 0.001, on_frame=record)
        for k in range(periods):
            ticker.wait()
            bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
            controlword = (0x06, 0x07)[k] if k < 2 else 0x0F
            code = 0 if k < 5 else min(200, 2 * (k - 5))
            bus.send(can.Message(arbitration_id=0x301, data=controlword.to_bytes(2, "little"), is_extended_id=False))
            bus.send(can.Message(arbitration_id=0x201, data=code.to_bytes(2, "little", signed=True),
                                 is_extended_id=False))
        ticker.wait()
    finally:
        bus.shutdown()
    print("\n".join(lines))


if __name__ == "__main__":
    main()
