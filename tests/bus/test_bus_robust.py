"""Bad input and failures: garbage, slow readers, killed clients, a killed bus."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest
from bus_support import COUNTING_SENDER, BusFactory

from hil.bus.client import BusGoneError, BusNotRunningError
from hil.bus.wire import HEADER


def test_garbage_client_is_disconnected_and_others_keep_going(bus_name: str, run_dir: Path) -> None:
    with can.Bus(interface="hil", channel=bus_name) as a, can.Bus(interface="hil", channel=bus_name) as b:
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        raw.settimeout(5)
        raw.connect(str(run_dir / f"{bus_name}.bus"))
        raw.sendall(HEADER.pack(0xEE, 0, 0, 0, 0, 0, 0, 0) + b"garbage")
        reply = raw.recv(4096)  # an ERROR packet, then end of stream
        assert b"unknown packet kind" in reply
        assert raw.recv(4096) == b""
        raw.close()
        a.send(can.Message(arbitration_id=0x1, is_extended_id=False, data=b"\x01"))
        msg = b.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 0x1
    log = (run_dir / f"{bus_name}.log").read_text()
    assert "protocol error" in log


def test_frame_before_hello_and_oversized_packets_are_refused(bus_name: str, run_dir: Path) -> None:
    for packet in (HEADER.pack(1, 0, 1, 0, 0x1, 0, 0, 1) + b"\x00", HEADER.pack(1, 0, 1, 0, 0x1, 0, 0, 65000)):
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        raw.settimeout(5)
        raw.connect(str(run_dir / f"{bus_name}.bus"))
        raw.sendall(packet)
        assert b"reason" in raw.recv(4096)
        raw.close()


def test_slow_reader_is_overrun_and_disconnected_never_silent(start_bus: BusFactory) -> None:
    name = start_bus("--stall-timeout", "0.5")
    sender = can.Bus(interface="hil", channel=name)
    good = can.Bus(interface="hil", channel=name)
    slow = can.Bus(interface="hil", channel=name)  # never reads until the end
    try:
        count = 250_000  # far more than the bus queues for one client
        received = 0
        msg = can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(8))
        t0 = time.monotonic()
        for i in range(count):
            sender.send(msg)
            if i % 64 == 0:
                while good.recv(timeout=0) is not None:
                    received += 1
        while received < count and time.monotonic() - t0 < 60:
            if good.recv(timeout=1) is not None:
                received += 1
        assert received == count, "the reading client lost frames"
        with pytest.raises(BusGoneError, match="overrun"):
            while slow.recv(timeout=2) is not None:
                pass
    finally:
        for bus in (sender, good, slow):
            bus.shutdown()


def test_client_killed_mid_stream(bus_name: str) -> None:
    with can.Bus(interface="hil", channel=bus_name) as rx, can.Bus(interface="hil", channel=bus_name) as tx:
        proc = subprocess.Popen([sys.executable, "-c", COUNTING_SENDER, bus_name])
        try:
            got = 0
            deadline = time.monotonic() + 20
            while got < 1000 and time.monotonic() < deadline:
                if rx.recv(timeout=1) is not None:
                    got += 1
            assert got == 1000
        finally:
            proc.kill()
            proc.wait(timeout=5)
        while rx.recv(timeout=0.2) is not None:
            pass
        tx.send(can.Message(arbitration_id=0x7, is_extended_id=False, data=b""))
        msg = rx.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 0x7


def test_bus_killed_gives_clients_a_clear_error(start_bus: BusFactory, run_dir: Path) -> None:
    name = start_bus()
    info = __import__("json").loads((run_dir / f"{name}.bus.json").read_text())
    bus = can.Bus(interface="hil", channel=name)
    try:
        os.kill(info["pid"], signal.SIGKILL)
        t0 = time.monotonic()
        with pytest.raises(BusGoneError, match="went away"):
            bus.recv(timeout=10)
        assert time.monotonic() - t0 < 5
        with pytest.raises(BusGoneError):
            bus.send(can.Message(arbitration_id=1, is_extended_id=False, data=b""))
    finally:
        bus.shutdown()
        (run_dir / f"{name}.bus").unlink(missing_ok=True)  # a SIGKILLed server cannot clean up
        (run_dir / f"{name}.bus.json").unlink(missing_ok=True)


def test_no_bus_says_how_to_start_one() -> None:
    with pytest.raises(BusNotRunningError, match="hil bus serve nosuchbus"):
        can.Bus(interface="hil", channel="nosuchbus")


def test_stale_socket_is_reused(start_bus: BusFactory, run_dir: Path) -> None:
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    stale.bind(str(run_dir / "stale.bus"))
    stale.close()  # a socket file nobody listens on, as a killed server leaves it
    name = start_bus(name="stale")
    with can.Bus(interface="hil", channel=name) as bus:
        assert bus.request("info")["ok"]  # type: ignore[attr-defined]


BURST = """
import sys, can
bus = can.Bus(interface="hil", channel=sys.argv[1])
ident = int(sys.argv[2])
for i in range(2000):
    bus.send(can.Message(arbitration_id=ident, is_extended_id=False, data=i.to_bytes(2, "little")))
bus.request("info")  # a round trip: everything sent has reached the bus
bus.shutdown()
"""


def test_one_global_order_seen_by_every_receiver(bus_name: str) -> None:
    receivers = [can.Bus(interface="hil", channel=bus_name) for _ in range(3)]
    senders = [subprocess.Popen([sys.executable, "-c", BURST, bus_name, str(0x100 + k)]) for k in range(3)]
    try:
        for proc in senders:
            assert proc.wait(timeout=60) == 0
        seen = []
        for bus in receivers:
            frames = []
            while (msg := bus.recv(timeout=1.0)) is not None:
                frames.append((msg.arbitration_id, bytes(msg.data), msg.timestamp))
            seen.append(frames)
        assert len(seen[0]) == 6000
        assert seen[0] == seen[1] == seen[2]
        for ident in (0x100, 0x101, 0x102):  # and each sender's own order is kept
            assert [f[1] for f in seen[0] if f[0] == ident] == [i.to_bytes(2, "little") for i in range(2000)]
    finally:
        for proc in senders:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for bus in receivers:
            bus.shutdown()


def test_tcp_listener_on_loopback_when_asked(start_bus: BusFactory, run_dir: Path) -> None:
    name = start_bus("--tcp", "0")
    info = __import__("json").loads((run_dir / f"{name}.bus.json").read_text())
    host, port = info["tcp"]
    assert host == "127.0.0.1"
    with can.Bus(interface="hil", channel=name, address=f"127.0.0.1:{port}") as a, \
            can.Bus(interface="hil", channel=name) as b:
        a.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b"tcp"))
        msg = b.recv(timeout=2)
        assert msg is not None and bytes(msg.data) == b"tcp"
    with pytest.raises(BusNotRunningError, match="loopback only"):
        can.Bus(interface="hil", channel=name, address="192.0.2.1:1")


def _raw_client(run_dir: Path, name: str) -> socket.socket:
    raw = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    raw.settimeout(5)
    raw.connect(str(run_dir / f"{name}.bus"))
    return raw


def _bus_still_serves(name: str) -> None:
    with can.Bus(interface="hil", channel=name) as a, can.Bus(interface="hil", channel=name) as b:
        a.send(can.Message(arbitration_id=0x2, is_extended_id=False, data=b"ok"))
        msg = b.recv(timeout=5)
        assert msg is not None and bytes(msg.data) == b"ok"


def _hello_reply(run_dir: Path, name: str, body: bytes) -> bytes:
    """Everything the server answers a raw HELLO carrying ``body`` until it closes the connection."""
    raw = _raw_client(run_dir, name)
    raw.sendall(HEADER.pack(2, 0, 0, 0, 0, 0, 0, len(body)) + body)
    reply = b""
    while chunk := raw.recv(65536):
        reply += chunk
    raw.close()
    return reply


@pytest.mark.parametrize("body", [
    b"[" * 100_000 + b"]" * 100_000,  # nested far beyond the recursion limit
    b'{"name": "x", "segments": [[[[[[[[[[[[""]]]]]]]]]]]]}',
    b'{"name": "x", "segments": [""], "filters": [{"can_id": 1e400, "can_mask": 2047}]}',  # 1e400: infinity
    b'{"name": "x", "segments": [""], "filters": [{"can_id": NaN, "can_mask": 2047}]}',
])
def test_hostile_hello_disconnects_only_its_sender(bus_name: str, run_dir: Path, body: bytes) -> None:
    assert b"reason" in _hello_reply(run_dir, bus_name, body[:59_999])
    _bus_still_serves(bus_name)


@pytest.mark.parametrize("body", [
    b'{"name": "\\ud800", "segments": [""]}',  # JSON admits a lone surrogate; UTF-8 does not (found by bench/fuzz.py)
    b'{"name": "x", "segments": ["\\udfff"]}',
])
def test_hello_with_a_name_that_is_not_text_is_refused_without_a_traceback(bus_name: str, run_dir: Path,
                                                                           body: bytes) -> None:
    assert b"UTF-8 text" in _hello_reply(run_dir, bus_name, body)
    _bus_still_serves(bus_name)
    assert "Traceback" not in (run_dir / f"{bus_name}.log").read_text(errors="replace")


def test_non_finite_filter_is_refused_by_the_client_with_a_clear_error(bus_name: str) -> None:
    with pytest.raises(ValueError, match="bad CAN filter"):
        can.Bus(interface="hil", channel=bus_name, can_filters=[{"can_id": float("inf"), "can_mask": 0x7FF}])
    _bus_still_serves(bus_name)


@pytest.mark.parametrize("transport", ["ring", "relay"])
def test_fault_requests_are_checked_and_bounded(start_bus: BusFactory, transport: str) -> None:
    name = start_bus("--transport", transport)
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        for bad in ({"delay": float("inf")}, {"delay": float("nan")}, {"count": float("inf")}):
            with pytest.raises(ValueError, match="finite"):  # refused before it leaves the client
                ctl.request("inject", action="delay", can_id=0x1, **{"delay": 0.1, **bad})  # type: ignore[attr-defined]
        for bad in ({"delay": 1e300}, {"count": 1e300}, {"count": 2**40}, {"sender": "\ud800"}):
            reply = ctl.request("inject", action="delay", can_id=0x1, **{"delay": 0.1, **bad})  # type: ignore[attr-defined]
            assert reply["ok"] is False and "fault" in reply["error"]
        answers = [ctl.request("inject", action="drop", can_id=0x5, count=1)["ok"]  # type: ignore[attr-defined]
                   for _ in range(1000)]
        assert answers.count(True) == 32 and not any(answers[32:])
        info = ctl.request("info")  # type: ignore[attr-defined]
        assert info["ok"] and len(info["faults"]) == 32
    _bus_still_serves(name)


def test_relay_sender_waits_under_back_pressure_after_a_short_recv(start_bus: BusFactory) -> None:
    """A send after recv(timeout=0.01) waits for the wire; it neither fails with EAGAIN nor ends the bus."""
    name = start_bus("--transport", "relay", "--stall-timeout", "0.5")
    with can.Bus(interface="hil", channel=name) as sender, can.Bus(interface="hil", channel=name) as slow:
        assert sender.recv(timeout=0.01) is None  # leaves no timeout behind on the socket
        msg = can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(8))
        for _ in range(200_000):  # far beyond what the server queues for the slow reader
            sender.send(msg)
        with pytest.raises(BusGoneError, match="overrun"):
            while slow.recv(timeout=2) is not None:
                pass
        sender.send(msg)  # the sender is still connected
