"""``hil demo``: a first look at the emulated bus (to be replaced by the SCARA experiment).

Starts a bus process and three node processes that exchange SYNC-driven traffic in lock-step
time, records the bus, and prints what it saw.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import can

from hil.bus.client import control

NODE = """
import sys, can
from hil.bus import Periodic, timebase_for
name, role = sys.argv[1], sys.argv[2]
bus = can.Bus(interface="hil", channel=name, timed=True, client_name=role)
clock = timebase_for(bus)
if role == "master":
    tick = Periodic(clock, 0.001, start=0.0)
    for k in range(20):
        tick.wait()
        bus.send(can.Message(arbitration_id=0x80, is_extended_id=False, data=b""))
    tick.wait()
    bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""))
else:
    node = int(role[-1])
    count = 0
    while (msg := clock.recv_until(clock.now() + 1.0)) is not None and msg.arbitration_id != 0x7FF:
        if msg.arbitration_id == 0x80:
            count += 1
            bus.send(can.Message(arbitration_id=0x180 + node, is_extended_id=False, data=count.to_bytes(2, "little")))
bus.shutdown()
"""


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser("demo", help="run the demo", description=__doc__)
    parser.add_argument("--output", type=Path, default=Path("demo-output"), help="where to write the bus log")
    parser.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    args.output.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("HIL_RUN_DIR", tempfile.mkdtemp(prefix="hil-demo-"))
    name = f"demo{os.getpid()}"
    log = args.output / "bus.asc"
    hil = [sys.executable, "-m", "hil.cli.main"]
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(subprocess.Popen([*hil, "bus", "serve", name, "--mode", "lockstep", "--hold"]))
        _wait_for_bus(name)
        procs.append(subprocess.Popen([*hil, "bus", "record", name, str(log), "--count", "61"]))
        procs += [subprocess.Popen([sys.executable, "-c", NODE, name, role]) for role in ("master", "node1", "node2")]
        with control(name) as ctl:
            deadline = time.monotonic() + 20
            while len([c for c in ctl.request("info")["clients"] if c["segments"]]) < 4:
                if time.monotonic() > deadline:
                    raise TimeoutError("the demo's nodes did not join the bus")
                time.sleep(0.05)
            ctl.request("release")
        for proc in procs[1:]:
            proc.wait(timeout=60)
        print(f"\n{log.read_text(errors='replace')}")
        print(f"bus log written to {log}")
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
    return 0


def _wait_for_bus(name: str) -> None:
    deadline = time.monotonic() + 10
    while True:
        try:
            can.Bus(interface="hil", channel=name, control_only=True).shutdown()
            return
        except can.CanError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
