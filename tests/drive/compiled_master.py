"""A scripted timed peer of one drive for the compiled-loop test (test_drive_compiled.py):

    python compiled_master.py BUS PERIODS SEED

It is the drive's master and its mechanics at once, on the bus and its ``mech`` segment: every 1 ms it
sends the shaft state (a random walk, some periods none, once a non-finite angle) and SYNC at k T, and
RPDO1 (random D/A codes, some beyond the 12-bit range, some periods none) at k T + 300 us, with the
controlword's handshake, refreshes, a fault reset, an SDO read and a mode change to the analog speed
mode. It prints every frame the drive sends as ``bus-time segment id data`` lines.
"""

from __future__ import annotations

import math
import random
import struct
import sys

import can

from hil.bus import timebase_for

PERIOD = 0.001
COMMAND_AT = 0.0003  # s after SYNC: the card's RPDO1 comes later in the period
SHAFT = struct.Struct("<dd")


def main() -> None:
    bus_name, periods, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    rng = random.Random(seed)
    bus = can.Bus(interface="hil", channel=bus_name, timed=True, client_name="master", extra_segments="mech")
    clock = timebase_for(bus)
    lines: list[str] = []

    def drain(until: float) -> None:
        while (msg := clock.recv_until(until)) is not None:
            segment = "mech" if msg.channel == "mech" else "can"
            lines.append(f"{clock.now():.6f} {segment} {msg.arbitration_id:03X} {bytes(msg.data).hex()}")

    def send(cob: int, data: bytes, channel: str | None = None) -> None:
        bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False, channel=channel))

    try:
        deadline = clock.now() + 10.0
        while True:
            msg = clock.recv_until(deadline)
            if msg is None:
                raise SystemExit("no boot-up from the drive within 10 s of bus time")
            if msg.arbitration_id == 0x701 and bytes(msg.data) == b"\x00":
                break
        send(0x000, bytes([0x01, 0x01]))
        start = math.ceil(clock.now() / PERIOD + 1) * PERIOD
        angle, velocity = 0.0, 0.0
        for k in range(periods):
            t = start + k * PERIOD
            drain(t)
            velocity = 0.98 * velocity + rng.gauss(0.0, 5.0)
            angle += velocity * PERIOD
            if k == 1500:
                send(0x181, SHAFT.pack(math.nan, velocity), "mech")  # the encoder alarm: fault
            elif not (700 <= k < 720 or rng.random() < 0.01):
                send(0x181, SHAFT.pack(angle, velocity), "mech")
            send(0x080, b"")
            drain(t + COMMAND_AT)
            controlword = {0: 0x06, 1: 0x07, 2: 0x0F, 1510: 0x80, 1511: 0x06, 1512: 0x07, 1513: 0x0F}.get(k)
            if controlword is None and k % 100 == 50:
                controlword = 0x0F  # the card's refresh
            if controlword is not None:
                send(0x301, controlword.to_bytes(2, "little"))
            if k == 1200:
                send(0x601, bytes([0x40, 0x64, 0x60, 0x00, 0, 0, 0, 0]))  # SDO upload of 0x6064
            if k == 1800:
                send(0x601, bytes([0x2F, 0x60, 0x60, 0x00, 0xFE, 0, 0, 0]))  # 0x6060 := -2 (analog speed)
            if not (900 <= k < 905 or rng.random() < 0.01):
                code = rng.choice([rng.randint(-300, 300), rng.randint(-2047, 2047), rng.randint(-5000, 5000)])
                send(0x201, code.to_bytes(2, "little", signed=True))
        drain(start + periods * PERIOD)
    finally:
        bus.shutdown()
    print("\n".join(lines))


if __name__ == "__main__":
    main()
