"""One bus contract, run over every bus kind: the hil bus and python-can's virtual bus.

Subclasses change only how a bus is opened (python-can back2back_test style).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

_channels = itertools.count()


def frame(arbitration_id: int = 0x123, data: bytes = b"\x01\x02\x03", **kw: Any) -> can.Message:
    kw.setdefault("is_extended_id", arbitration_id > 0x7FF)
    return can.Message(arbitration_id=arbitration_id, data=data, **kw)


class BusContract:
    opened: list[can.BusABC]

    def open(self, **kw: Any) -> can.BusABC:
        raise NotImplementedError

    @pytest.fixture(autouse=True)
    def _cleanup(self) -> Iterator[None]:
        self.opened = []
        yield
        for bus in self.opened:
            bus.shutdown()

    def bus(self, **kw: Any) -> can.BusABC:
        bus = self.open(**kw)
        self.opened.append(bus)
        return bus

    def test_send_receive(self) -> None:
        a, b = self.bus(), self.bus()
        a.send(frame(0x123, b"\xde\xad"))
        msg = b.recv(timeout=2)
        assert msg is not None
        assert (msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.dlc) == (0x123, b"\xde\xad", False, 2)
        assert b.recv(timeout=0.05) is None
        assert a.recv(timeout=0.05) is None, "a sender does not see its own frame unless it asks"

    def test_filters_hold_from_the_first_frame(self) -> None:
        """Frames sent while a filtered bus joins never reach it: its filters come with the join."""
        sender = self.bus()
        stop = threading.Event()

        def flood() -> None:
            while not stop.is_set():
                sender.send(frame(0x7FF, b"\x00"))
                time.sleep(0)

        thread = threading.Thread(target=flood, daemon=True)
        thread.start()
        strays: list[int] = []
        try:
            for _ in range(20):
                b = self.bus(can_filters=[{"can_id": 0x100, "can_mask": 0x7FF, "extended": False}])
                while (msg := b.recv(timeout=0.01)) is not None:
                    strays.append(msg.arbitration_id)
                b.shutdown()
                self.opened.remove(b)
        finally:
            stop.set()
            thread.join(5)
        assert strays == [], f"{len(strays)} frames outside the filters reached a bus that was joining"

    def test_extended_id(self) -> None:
        a, b = self.bus(), self.bus()
        a.send(frame(0x1ABCDEF0, b"\x00", is_extended_id=True))
        msg = b.recv(timeout=2)
        assert msg is not None and msg.is_extended_id and msg.arbitration_id == 0x1ABCDEF0

    def test_receive_own_messages(self) -> None:
        a, b = self.bus(receive_own_messages=True), self.bus()
        a.send(frame())
        own = a.recv(timeout=2)
        assert own is not None and own.arbitration_id == 0x123
        other = b.recv(timeout=2)
        assert other is not None

    def test_filters(self) -> None:
        a = self.bus()
        b = self.bus(can_filters=[{"can_id": 0x100, "can_mask": 0x700, "extended": False}])
        for ident in (0x100, 0x1FF, 0x200, 0x0FF, 0x17F):
            a.send(frame(ident))
        got = []
        while (msg := b.recv(timeout=0.3)) is not None:
            got.append(msg.arbitration_id)
        assert got == [0x100, 0x1FF, 0x17F]
        b.set_filters(None)
        a.send(frame(0x200))
        msg = b.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 0x200

    def test_fd_remote_and_error_frames_pass(self) -> None:
        a, b = self.bus(), self.bus()
        a.send(frame(0x10, bytes(range(64)), is_fd=True, bitrate_switch=True))
        a.send(can.Message(arbitration_id=0x11, is_extended_id=False, is_remote_frame=True, dlc=4))
        a.send(can.Message(is_error_frame=True, arbitration_id=0x20000004, is_extended_id=True, data=bytes(8)))
        fd, remote, error = (b.recv(timeout=2) for _ in range(3))
        assert fd is not None and fd.is_fd and fd.bitrate_switch and bytes(fd.data) == bytes(range(64))
        assert remote is not None and remote.is_remote_frame and remote.dlc == 4
        assert error is not None and error.is_error_frame

    def test_fifo_order_and_timestamps(self) -> None:
        a, b = self.bus(), self.bus()
        for i in range(500):
            a.send(frame(0x300, i.to_bytes(2, "little")))
        got = [b.recv(timeout=2) for _ in range(500)]
        assert [int.from_bytes(m.data, "little") for m in got if m] == list(range(500))
        stamps = [m.timestamp for m in got if m]
        assert stamps == sorted(stamps)

    def test_many_clients(self) -> None:
        buses = [self.bus() for _ in range(8)]
        for i, bus in enumerate(buses):
            bus.send(frame(0x400 + i))
        for i, bus in enumerate(buses):
            seen = set()
            while (msg := bus.recv(timeout=0.3)) is not None:
                seen.add(msg.arbitration_id)
            assert seen == {0x400 + j for j in range(8) if j != i}

    def test_client_leaves_others_continue(self) -> None:
        a, b, c = self.bus(), self.bus(), self.bus()
        c.shutdown()
        c.shutdown()  # idempotent
        a.send(frame())
        assert b.recv(timeout=2) is not None


class TestVirtual(BusContract):
    def open(self, **kw: Any) -> can.BusABC:
        if not hasattr(self, "channel"):
            self.channel = f"contract-{next(_channels)}"
        return can.Bus(interface="virtual", channel=self.channel, **kw)

    @pytest.fixture(autouse=True)
    def _fresh_channel(self) -> None:
        self.channel = f"contract-{next(_channels)}"


class TestHil(BusContract):
    @pytest.fixture(autouse=True)
    def _bus(self, bus_name: str) -> None:
        self.name = bus_name

    def open(self, **kw: Any) -> can.BusABC:
        return can.Bus(interface="hil", channel=self.name, **kw)

    def test_timestamps_are_the_bus_clock(self) -> None:
        a, b = self.bus(), self.bus()
        assert isinstance(b, can.BusABC)
        before = b.now()  # type: ignore[attr-defined]
        a.send(frame())
        msg = b.recv(timeout=2)
        after = b.now()  # type: ignore[attr-defined]
        assert msg is not None and before <= msg.timestamp <= after + 1e-3
        time.sleep(0.01)
        assert b.now() > after  # type: ignore[attr-defined]

    def test_segments_are_separate_wires(self) -> None:
        main = self.bus()
        mech = can.Bus(interface="hil", channel=f"{self.name}/mech")
        both = can.Bus(interface="hil", channel=self.name, extra_segments="mech")
        self.opened += [mech, both]
        main.send(frame(0x10))
        mech.send(frame(0x20))
        got = {(m.arbitration_id, m.channel) for m in (both.recv(timeout=2), both.recv(timeout=2)) if m}
        assert got == {(0x10, self.name), (0x20, "mech")}
        assert mech.recv(timeout=0.1) is None, "the main segment's frame must not reach the mech segment"
        both.send(frame(0x30, channel="mech"))
        msg = mech.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 0x30
        assert main.recv(timeout=0.1) is None
