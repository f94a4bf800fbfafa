"""Tools on the hil bus: canopen, python-can's logger, record, bridge, list, fault injection."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import canopen
import pytest
from bus_support import BusFactory
from support import wait_clients, wait_for

HIL = [sys.executable, "-m", "hil.cli.main"]


def hil(*args: str, timeout: float = 20) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*HIL, *args], capture_output=True, text=True, timeout=timeout)


def test_canopen_network_attaches(bus_name: str) -> None:
    network = canopen.Network()
    network.connect(interface="hil", channel=bus_name)
    try:
        with can.Bus(interface="hil", channel=bus_name) as peer:
            network.send_message(0x000, [0x01, 0x00])  # NMT start all
            msg = peer.recv(timeout=2)
            assert msg is not None and (msg.arbitration_id, bytes(msg.data)) == (0x000, b"\x01\x00")
            seen: list[int] = []
            network.subscribe(0x701, lambda cob, data, ts: seen.append(cob))
            peer.send(can.Message(arbitration_id=0x701, is_extended_id=False, data=b"\x05"))
            wait_for(lambda: seen, 5, "the canopen subscription seeing 0x701")
            assert seen == [0x701]
    finally:
        network.disconnect()


def test_python_can_logger_attaches(bus_name: str, tmp_path: Path) -> None:
    log = tmp_path / "out.log"
    # SIGINT back to its default in the child: a suite started in the background (`make test &`) ignores
    # it, the child would inherit that, and Python then never turns Ctrl-C into KeyboardInterrupt
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "hil", "-c", bus_name, "-f", str(log)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        with can.Bus(interface="hil", channel=bus_name) as bus:
            wait_clients(bus_name, 2)  # can.logger attached
            for i in range(3):
                bus.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=bytes([i])))

            def logger_took_them() -> bool:  # delivered to its process and taken from its queue
                clients = bus.request("info")["clients"]  # type: ignore[attr-defined]
                mine = [c for c in clients if c.get("pid") == logger.pid]
                return bool(mine) and mine[0]["delivered"] >= 3 and not mine[0].get("queued")

            wait_for(logger_took_them, 30, "can.logger taking the three frames")
    finally:
        logger.send_signal(signal.SIGINT)  # can.logger closes its file on Ctrl-C
        try:
            logger.wait(timeout=60)
        except subprocess.TimeoutExpired:
            logger.kill()
            logger.wait(timeout=10)
            pytest.fail("can.logger did not stop on Ctrl-C")
    lines = [line for line in log.read_text().splitlines() if "321#" in line]
    assert [line.split()[2] for line in lines] == ["321#00", "321#01", "321#02"]


@pytest.mark.slow
def test_record_writes_asc_with_bus_timestamps(bus_name: str, tmp_path: Path) -> None:
    out = tmp_path / "rec.asc"
    rec = subprocess.Popen([*HIL, "bus", "record", bus_name, str(out), "--count", "2"], stdout=subprocess.PIPE)
    try:
        wait_clients(bus_name, 1)  # the recorder attached
        assert hil("bus", "send", bus_name, "123#DEADBEEF").returncode == 0
        assert hil("bus", "send", bus_name, "1ABCDEF0#00").returncode == 0
        assert rec.wait(timeout=20) == 0
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()
    frames = list(can.ASCReader(str(out)))
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in frames] == [
        (0x123, False, b"\xde\xad\xbe\xef"), (0x1ABCDEF0, True, b"\x00")]


def test_bridge_joins_two_buses_without_echo(start_bus: BusFactory) -> None:
    left, right = start_bus(), start_bus()
    bridge = subprocess.Popen([*HIL, "bus", "bridge", left, "--to", f"hil:{right}"], stdout=subprocess.DEVNULL)
    try:
        with can.Bus(interface="hil", channel=left) as a, can.Bus(interface="hil", channel=right) as b:
            wait_clients(left, 2)  # the bridge attached to both sides
            wait_clients(right, 2)
            a.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"L"))
            b.send(can.Message(arbitration_id=0x20, is_extended_id=False, data=b"R"))
            got_b, got_a = b.recv(timeout=5), a.recv(timeout=5)
            assert got_b is not None and got_b.arbitration_id == 0x10
            assert got_a is not None and got_a.arbitration_id == 0x20
            assert a.recv(timeout=0.3) is None and b.recv(timeout=0.3) is None, "a frame came back: echo loop"
    finally:
        bridge.terminate()
        bridge.wait(timeout=10)


def test_list_shows_buses_and_clients(bus_name: str) -> None:
    with can.Bus(interface="hil", channel=bus_name, client_name="drive7"):
        out = hil("bus", "list")
    assert out.returncode == 0
    assert bus_name in out.stdout and "drive7" in out.stdout


@pytest.mark.parametrize(("action", "expect"), [("drop", "dropped"), ("error", "error"), ("delay", "delayed")])
def test_fault_injection_from_the_command_line(bus_name: str, action: str, expect: str) -> None:
    extra = ["--delay", "0.3"] if action == "delay" else []
    result = hil("bus", "inject", bus_name, action, "--id", "0x123", "--count", "2", *extra)
    assert result.returncode == 0, result.stderr
    with can.Bus(interface="hil", channel=bus_name) as tx, can.Bus(interface="hil", channel=bus_name) as rx:
        t0 = time.monotonic()
        for ident in (0x123, 0x124, 0x123, 0x123):
            tx.send(can.Message(arbitration_id=ident, is_extended_id=False, data=b"\x00"))
        got = []
        while (msg := rx.recv(timeout=1.0)) is not None:
            got.append((msg.arbitration_id if not msg.is_error_frame else "ERR", time.monotonic() - t0))
        ids = [g[0] for g in got]
        if expect == "dropped":
            assert ids == [0x124, 0x123]
        elif expect == "error":
            assert ids == ["ERR", 0x124, "ERR", 0x123]
        else:
            assert sorted(ids) == [0x123, 0x123, 0x123, 0x124]
            assert ids[:2] == [0x124, 0x123]  # the two delayed frames arrive last
            assert all(dt > 0.25 for ident, dt in got[2:])
        info = tx.request("info")  # type: ignore[attr-defined]
        assert info["faults"] == [] and any(action in line for line in info["injected"])


def test_busoff_client_cannot_send(bus_name: str) -> None:
    with can.Bus(interface="hil", channel=bus_name, client_name="victim") as victim, \
            can.Bus(interface="hil", channel=bus_name) as rx:
        assert hil("bus", "busoff", bus_name, "victim").returncode == 0
        err = victim.recv(timeout=2)
        assert err is not None and err.is_error_frame
        victim.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b""))
        assert rx.recv(timeout=0.3) is None
        assert hil("bus", "busoff", bus_name, "victim", "--recover").returncode == 0
        victim.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b""))
        msg = rx.recv(timeout=2)
        assert msg is not None and msg.arbitration_id == 0x55


@pytest.mark.parametrize("spec", ["nosuch:x", "hil:", "virtual:x,junk"])
def test_bad_can_option_is_one_line_naming_valid_forms(spec: str) -> None:
    result = hil("bus", "bridge", "whatever", "--to", spec)
    assert result.returncode == 1
    assert result.stderr.count("\n") == 1 and result.stderr.startswith("error:")
    assert "hil:NAME" in result.stderr or "known interfaces" in result.stderr
