"""The node-side period API on the wall clock (virtual bus) and on the emulated lock-step clock."""

from __future__ import annotations

import time

import can
import pytest
from bus_support import BusFactory

from hil.bus import Periodic, timebase_for
from hil.bus.timebase import WallTimebase


def test_periodic_on_the_wall_clock_dispatches_frames_and_counts_missed() -> None:
    with can.Bus(interface="virtual", channel="periodic") as node, \
            can.Bus(interface="virtual", channel="periodic") as peer:
        clock = timebase_for(node)
        assert isinstance(clock, WallTimebase)
        got: list[int] = []
        ticker = Periodic(clock, 0.01, on_frame=lambda m: got.append(m.arbitration_id))
        peer.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b""))
        assert ticker.wait() == 1
        assert got == [0x42]
        assert clock.now() >= ticker.deadline(1)
        time.sleep(0.035)  # an overrun: boundaries 2 and 3 pass while we are busy
        index = ticker.wait()
        assert index >= 4 and ticker.missed >= 2


def test_periodic_in_lockstep_is_exact(start_bus: BusFactory) -> None:
    name = start_bus("--mode", "lockstep")
    with can.Bus(interface="hil", channel=name, timed=True) as bus:
        ticker = Periodic(timebase_for(bus), 0.001, start=0.0)
        stamps = []
        for _ in range(5):
            ticker.wait()
            stamps.append(bus.now())  # type: ignore[attr-defined]
        assert stamps == pytest.approx([0.001, 0.002, 0.003, 0.004, 0.005], abs=1e-12)
        assert ticker.missed == 0


def test_periodic_rejects_a_bad_period() -> None:
    with can.Bus(interface="virtual", channel="p2") as bus, pytest.raises(ValueError):
        Periodic(timebase_for(bus), 0.0)

