"""The ring transport's pure-Python path: the bus suites again, with the compiled accelerator off.

``hil._native`` (hil/_native.c) is optional; without it every process uses hil.futex's ctypes
path, which speaks the same futex protocol. ``HIL_PURE_PYTHON=1`` selects that path on purpose,
so here the contract, lock-step and robustness suites run once more in a fresh interpreter with
it set (the bus server, started by the suites, inherits it), and a mixed bus (a compiled client
and a pure-Python client on one bus) exchanges frames both ways.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hil import futex

HERE = Path(__file__).resolve().parent
PEER = """
import sys, can
bus = can.Bus(interface="hil", channel=sys.argv[1])
msg = bus.recv(timeout=30)
assert msg is not None and msg.arbitration_id == 0x321
bus.send(can.Message(arbitration_id=0x322, is_extended_id=False, data=bytes(msg.data)[::-1]))
bus.recv(timeout=30)  # stay until told
bus.shutdown()
"""


@pytest.mark.slow
@pytest.mark.timeout(600)  # the suites' own limit below: beside four other test runs they take over 120 s
def test_bus_suites_pass_on_the_pure_python_path(run_dir: Path) -> None:
    env = {**os.environ, "HIL_PURE_PYTHON": "1"}
    suites = [str(HERE / name) for name in ("test_bus_contract.py", "test_bus_lockstep.py", "test_bus_robust.py")]
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *suites],
                            env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-2000:]
    assert " passed" in result.stdout


@pytest.mark.skipif(futex.native is None, reason="the compiled accelerator is not built here")
def test_compiled_and_pure_python_clients_share_a_bus(bus_name: str) -> None:
    env = {**os.environ, "HIL_PURE_PYTHON": "1"}
    with can.Bus(interface="hil", channel=bus_name) as bus:
        peer = subprocess.Popen([sys.executable, "-c", PEER, bus_name], env=env)
        try:
            for _ in range(300):  # until the peer has joined (it then receives this)
                bus.send(can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x01\x02\x03"))
                back = bus.recv(timeout=0.1)
                if back is not None:
                    break
            assert back is not None and back.arbitration_id == 0x322 and bytes(back.data) == b"\x03\x02\x01"
            bus.send(can.Message(arbitration_id=0x7, is_extended_id=False, data=b""))
            assert peer.wait(timeout=30) == 0
        finally:
            if peer.poll() is None:
                peer.kill()
                peer.wait()
