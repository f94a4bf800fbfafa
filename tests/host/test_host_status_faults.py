"""hil status shows fault injection (issue 14): the rules armed on the bus and the frames they touched
appear among the recent events, with the segment each rule acts on."""

from __future__ import annotations

import os
from collections.abc import Callable

import can
import pytest
from rich.console import Console

from hil.host.status import collect, render
from hil.memory import GlobalMemory


@pytest.mark.parametrize("transport", ["ring", "relay"])
def test_an_injected_fault_is_an_event_of_the_status(start_bus: Callable[..., str], transport: str) -> None:
    name = start_bus("--transport", transport, name=f"stf{transport}{os.getpid()}")
    mem = GlobalMemory.create(name, axes=1, sample_period=1e-3)  # hil status reads a system's memory and bus
    try:
        with can.Bus(interface="hil", channel=name) as tx, can.Bus(interface="hil", channel=name) as rx:
            assert tx.request("inject", action="drop", can_id=0x181, count=2)["ok"]  # type: ignore[attr-defined]
            tx.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"x"))
            tx.send(can.Message(arbitration_id=0x182, is_extended_id=False, data=b"y"))
            got = rx.recv(timeout=5)
            assert got is not None and got.arbitration_id == 0x182  # the rule dropped one and is armed
        st = collect(name, probe=0)
    finally:
        mem.remove()
        mem.close()
    events = [e["what"] for e in st.events if e["node"] == "bus"]
    assert any(e.startswith("fault armed: drop the next 1 frame(s) matching id 0x181") and e.endswith("on the CAN wire")
               for e in events), events
    assert any(e.startswith("fault: ") and "0x181" in e for e in events), events
    console = Console(width=200, record=True, color_system=None)
    console.print(render(st))
    assert "fault armed" in console.export_text()
