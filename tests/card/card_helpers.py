"""Helpers of the card tests (a uniquely named module: test files import it, never conftest)."""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from hil.joint_card.card import JointCard
from hil.memory import GlobalMemory
from hil.servo_drive import ServoDrive
from hil.servo_drive.link import InertiaLoad

_names = itertools.count()


def unique(prefix: str) -> str:
    return f"{prefix}{os.getpid()}x{next(_names)}"


def wait_for(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.005)


@dataclass
class Rig:
    """Cards and drives in this process, each a thread with its own bus client, sharing one real memory.

    On a ``hil`` bus in lock-step mode (the default of ``make_rig``) every card and drive is a timed
    client: the loops run in emulated time, so a loaded machine slows them down but cannot make a
    sample late. ``interface="virtual"`` runs them paced on the wall clock instead.
    """

    name: str
    host: GlobalMemory
    interface: str = "hil"
    channel: str = ""
    cards: dict[int, JointCard] = field(default_factory=dict)
    drives: dict[int, ServoDrive] = field(default_factory=dict)
    threads: list[threading.Thread] = field(default_factory=list)
    memories: list[GlobalMemory] = field(default_factory=list)

    def open_bus(self, receive_own_messages: bool = False) -> can.BusABC:
        if self.interface == "hil":
            return can.Bus(interface="hil", channel=self.channel, timed=True, receive_own_messages=receive_own_messages)
        return can.Bus(interface=self.interface, channel=self.channel, receive_own_messages=receive_own_messages)

    def _start(self, name: str, bus: can.BusABC, run: Callable[[], object]) -> None:
        def target() -> None:
            try:
                run()
            finally:
                bus.shutdown()  # a timed client that leaves lets the clock go on for the others

        thread = threading.Thread(target=target, daemon=True, name=name)
        thread.start()
        self.threads.append(thread)

    def add_drive(self, axis: int, inertia: float = 3e-4, damping: float = 1e-4) -> ServoDrive:
        bus = self.open_bus()
        drive = ServoDrive(bus, axis, link=InertiaLoad(axis, inertia, damping), axis=axis)
        self._start(f"drive{axis}", bus, drive.run)
        self.drives[axis] = drive
        return drive

    def add_card(self, axis: int, *, sync_producer: bool = False, **kwargs: object) -> JointCard:
        bus = self.open_bus(receive_own_messages=sync_producer)
        mem = GlobalMemory.open(self.name, side="card", card=axis - 1)
        self.memories.append(mem)
        card = JointCard(bus, mem, axis, sync_producer=sync_producer, **kwargs)  # type: ignore[arg-type]
        self._start(f"card{axis}", bus, card.run)
        self.cards[axis] = card
        return card

    def close(self) -> None:
        for card in self.cards.values():
            card.stop()
        for drive in self.drives.values():
            drive.stop()
        for thread in self.threads:
            thread.join(timeout=10)
        alive = [t.name for t in self.threads if t.is_alive()]
        for mem in self.memories:
            mem.close()
        assert not alive, f"threads did not stop: {alive}"


BusFactory = Callable[..., str]


def wait_clients(name: str, count: int, timeout: float = 20.0) -> None:
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len([c for c in ctl.request("info")["clients"] if c["segments"]]) >= count:  # type: ignore[attr-defined]
                return
            time.sleep(0.05)
    raise TimeoutError(f"{count} clients did not join bus {name}")

