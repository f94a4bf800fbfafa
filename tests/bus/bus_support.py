"""Helpers of the bus tests, imported by their own module name (``conftest`` is ambiguous across directories).

The ``start_bus`` and ``bus_name`` fixtures live in the root tests/conftest.py.
"""

from __future__ import annotations

from collections.abc import Callable

BusFactory = Callable[..., str]  # start_bus(*options, name=None) -> bus name

#: a client process that sends frames 0x500 as fast as it can, each with its count (8 bytes, little endian)
COUNTING_SENDER = """
import sys, can
bus = can.Bus(interface="hil", channel=sys.argv[1])
i = 0
while True:
    bus.send(can.Message(arbitration_id=0x500, is_extended_id=False, data=i.to_bytes(8, "little")))
    i += 1
"""
