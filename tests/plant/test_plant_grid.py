"""The plant's period grid is the SYNC's, to the nanosecond: in a lock-step SCARA second every shaft frame
is stamped at k T + q, the instant of that period's SYNC, so each drive latches it before that SYNC samples
it. With the grid in floating point (``origin + index * period``), 608 of 4,000 came one nanosecond late and
were taken a period late (docs/architecture.md "Latest")."""

from __future__ import annotations

import dataclasses

import can
import pytest
from support import unique_name

from hil.host.session import Host
from hil.host.system import TimeMode, load_system
from hil.plant.link import SEGMENT, SHAFT_ID_BASE

QUANTUM_NS = 10_000  # the system file's lock-step frame latency


@pytest.mark.slow
def test_every_shaft_frame_is_stamped_with_its_periods_sync() -> None:
    system = dataclasses.replace(load_system("scara", name=unique_name("grid")), time_mode=TimeMode.LOCKSTEP)
    period_ns = round(system.sample_period * 1e9)
    with Host.up(system) as host:
        host.servo_on()
        with can.Bus(interface="hil", channel=f"{system.bus.name}/{SEGMENT}", client_name="stamps") as mech:
            host.run(1.0)
            stamps = []
            while (msg := mech.recv(timeout=0.5)) is not None:
                if SHAFT_ID_BASE < msg.arbitration_id <= SHAFT_ID_BASE + len(system.axes):
                    stamps.append(round(float(msg.timestamp) * 1e9))
    assert len(stamps) >= 3_900
    assert [t for t in stamps if t % period_ns != QUANTUM_NS] == []
