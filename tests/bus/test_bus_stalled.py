"""A lock-step client that is alive but never waits holds the clock: the bus's info names it."""

from __future__ import annotations

import os
import threading
import time

import can
import pytest
from bus_support import BusFactory


def _stalls(control: can.BusABC) -> dict[str, float]:
    info = control.request("info")  # type: ignore[attr-defined]
    return {c["name"]: c["stalled_s"] for c in info["clients"]}


def test_a_timed_client_that_never_waits_is_named_and_the_waiting_ones_are_not(start_bus: BusFactory) -> None:
    name = start_bus("--mode", "lockstep")
    hung = can.Bus(interface="hil", channel=name, timed=True, client_name="hung-card")
    session = can.Bus(interface="hil", channel=name, timed=True, client_name="session", holds_clock=True)
    waiting = can.Bus(interface="hil", channel=name, timed=True, client_name="drive")
    control = can.Bus(interface="hil", channel=name, control_only=True, client_name="status")
    waited = threading.Thread(target=waiting.recv, kwargs={"timeout": 0.001}, daemon=True)
    try:
        waited.start()  # waits for an emulated millisecond that the hung client never lets come
        deadline = time.monotonic() + 60
        while (stalls := _stalls(control))["hung-card"] < 1.0:
            assert time.monotonic() < deadline, f"the hung client was never reported: {stalls}"
            time.sleep(0.1)
        assert stalls["drive"] == 0.0  # it waits: not what holds the clock
        assert stalls["session"] == 0.0  # holds the clock on purpose
        assert stalls["status"] == 0.0  # untimed
    finally:
        hung.shutdown()
        session.shutdown()
        waited.join(timeout=30)
        for bus in (waiting, control):
            bus.shutdown()
    assert not waited.is_alive(), "the waiting client did not get its instant once the others left"


def test_relay_lockstep_reports_the_same(start_bus: BusFactory) -> None:
    name = start_bus("--mode", "lockstep", "--transport", "relay")
    with can.Bus(interface="hil", channel=name, timed=True, client_name="hung-card"), \
            can.Bus(interface="hil", channel=name, control_only=True, client_name="status") as control:
        deadline = time.monotonic() + 60
        while (stalls := _stalls(control))["hung-card"] < 1.0:
            assert time.monotonic() < deadline, f"the hung client was never reported: {stalls}"
            time.sleep(0.1)


@pytest.mark.parametrize("transport", ["ring", "relay"])
def test_info_names_each_local_client_by_process(start_bus: BusFactory, transport: str) -> None:
    """The pid of a local client's process (a supervisor finds a restarted node's connection by it)."""
    name = start_bus("--transport", transport)
    with can.Bus(interface="hil", channel=name, client_name="me") as me:
        info = me.request("info")  # type: ignore[attr-defined]
    assert {c["name"]: c["pid"] for c in info["clients"]}["me"] == os.getpid()
