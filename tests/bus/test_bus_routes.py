"""Routing on the fast path: after a client joins, leaves or changes its filters, a sender's frame goes out
with its targets computed in C (hil/_native.c ``route``), the same targets as SharedBus.route computes in
Python, and a tool that attaches to a running bus gets every frame sent after it joined."""

from __future__ import annotations

import contextlib
import random
from typing import Any

import can
import pytest
from bus_support import BusFactory

from hil import futex
from hil.bus.wire import EXTENDED

pytestmark = pytest.mark.skipif(futex.native is None, reason="the compiled accelerator is not built here")


def random_filters(rng: random.Random) -> list[dict[str, Any]] | None:
    if rng.random() < 0.2:
        return None  # every frame
    out = []
    for _ in range(rng.randrange(0, 4)):
        extended = rng.random() < 0.3
        bits = 29 if extended else 11
        f: dict[str, Any] = {"can_id": rng.getrandbits(bits), "can_mask": rng.choice([0, 0x7F0, 0x7FF, 0x700,
                                                                                       rng.getrandbits(bits)])}
        if rng.random() < 0.7:
            f["extended"] = extended
        out.append(f)
    return out


def test_the_c_routes_are_the_python_routes_for_random_filters(start_bus: BusFactory) -> None:
    rng = random.Random(2412)
    name = start_bus()
    with contextlib.ExitStack() as stack:
        sender = stack.enter_context(can.Bus(interface="hil", channel=name, client_name="sender",
                                             receive_own_messages=True))
        slots = [sender._port.index]  # type: ignore[attr-defined]
        for k in range(10):
            channel = name if rng.random() < 0.7 else f"{name}/mech"
            bus = stack.enter_context(can.Bus(interface="hil", channel=channel, client_name=f"r{k}",
                                              can_filters=random_filters(rng),
                                              receive_own_messages=rng.random() < 0.5))
            if rng.random() < 0.5:
                bus.set_wake_filters(random_filters(rng))  # type: ignore[attr-defined]
            slots.append(bus._port.index)  # type: ignore[attr-defined]
        port: Any = sender._port  # type: ignore[attr-defined]
        shared = port.shared
        checked = 0
        for _ in range(400):
            index = rng.choice(slots)  # as if it sent: its own frames reach it only with receive_own
            gseg = rng.choice([0, 1])
            extended = rng.random() < 0.3
            arb = rng.getrandbits(29 if extended else 11)
            flags = EXTENDED if extended else 0
            with shared.locked():
                shared.refresh()
                python = tuple((i, extra) for i, _, _, extra in shared.route(gseg, arb, extended, index))
                c = futex.native.route(shared.base, index, gseg, arb, flags)  # type: ignore[union-attr]
                shared.refresh()
                shared._generation = -1  # (the routes cached above were for one sender alone)
            assert c == python, (gseg, hex(arb), extended)
            checked += bool(python)
        assert checked > 50  # most frames reach somebody: the comparison is not of empty routes


def test_a_tool_attached_to_a_running_bus_gets_every_frame_sent_after_it_joined(start_bus: BusFactory) -> None:
    name = start_bus()
    with can.Bus(interface="hil", channel=name, client_name="sender") as sender, \
            can.Bus(interface="hil", channel=name, client_name="first") as first:
        msg = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x00")
        for i in range(20):  # the routes are built and cached for this generation
            msg.data = bytearray([i])
            sender.send(msg)
        with can.Bus(interface="hil", channel=name, client_name="tool",
                     can_filters=[{"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]) as tool:
            port: Any = sender._port  # type: ignore[attr-defined]
            assert port.shared.native_generation != port.header.generation  # the sender's routes are stale
            for i in range(20, 40):
                msg.data = bytearray([i])
                sender.send(msg)
            got = [tool.recv(timeout=5.0) for _ in range(20)]
            assert [m.data[0] if m is not None else None for m in got] == list(range(20, 40))
            # and it went out on the fast path: the sender never rebuilt its routes in Python
            assert port.shared.native_generation != port.header.generation
        firsts = [first.recv(timeout=5.0) for _ in range(40)]
        assert [m.data[0] if m is not None else None for m in firsts] == list(range(40))


def test_a_receiver_orders_ties_by_the_names_of_this_generation(start_bus: BusFactory) -> None:
    """Frames due at one instant are handed out by identifier, then sender name: a receiver that never
    sends (never rebuilds its routes) still orders by the name of a slot's new client."""
    name = start_bus("--mode", "lockstep", "--hold")
    with can.Bus(interface="hil", channel=name, client_name="receiver") as receiver, \
            can.Bus(interface="hil", channel=name, control_only=True) as ctl, \
            can.Bus(interface="hil", channel=name, client_name="mm") as mm:
        zz = can.Bus(interface="hil", channel=name, client_name="zz")
        slot = zz._port.index  # type: ignore[attr-defined]
        zz_msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=b"z")
        mm_msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=b"m")

        def send_both(a: can.BusABC, a_msg: can.Message) -> list[str]:
            ctl.request("hold")  # type: ignore[attr-defined]
            a.send(a_msg)
            mm.send(mm_msg)
            ctl.request("release")  # type: ignore[attr-defined]
            got = [receiver.recv(timeout=5.0) for _ in range(2)]
            return [bytes(m.data).decode() if m is not None else "?" for m in got]

        assert send_both(zz, zz_msg) == ["m", "z"]  # "mm" < "zz"
        zz.shutdown()
        with can.Bus(interface="hil", channel=name, client_name="aa") as aa:
            assert aa._port.index == slot  # type: ignore[attr-defined]  # the slot "zz" had
            aa_msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=b"a")
            assert send_both(aa, aa_msg) == ["a", "m"]  # "aa" < "mm": the slot's name now
