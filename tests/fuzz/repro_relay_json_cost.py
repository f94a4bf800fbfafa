"""Reproducer (issue 12, found by the fuzz campaign): on the relay transport one client's large, nested
REQUEST payloads stall every other client's frames, because the bus server parses and walks each
payload (``hil.bus.wire.decode_json``: json.loads, then the recursive ``_depth`` over every element) on
its one event loop before refusing it.

    .venv/bin/python tests/fuzz/repro_relay_json_cost.py [relay|ring]

Prints the frame round trip between two legitimate clients, quiet and while a third client sends
56 KB REQUEST packets of 4,000 nested lists (each within the depth limit). Measured on the shared
2-core machine (load ~10): relay 0.17 ms median / 1.7 ms max quiet, 27 ms median / 999 ms max under
attack; ring 0.05 / 2.6 ms quiet, 0.06 / 8.5 ms under attack (its frames bypass the server's loop).
The fix belongs in hil/bus/wire.py (bound the work before json.loads, e.g. a bracket-depth scan of
the raw bytes, and an iterative depth check that stops at the limit) and hil/bus/server.py (a
per-client budget for control payloads). Fixed by 976ed9c (control packets at most 16 KiB, nesting checked
on the bytes before any parse): relay 0.29 / 5.7 ms quiet, 0.25 / 7.5 ms under attack. Kept as the check
of that fix. Not collected by pytest (no test_ prefix).
"""

from __future__ import annotations

import json
import os
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tests"), str(ROOT / "tests" / "fuzz")]
os.environ["HIL_RUN_DIR"] = RUN_DIR = tempfile.mkdtemp(prefix="hil-repro-")

import can  # noqa: E402
from fuzz_targets import packet  # noqa: E402
from support import start_bus_process, stop_process  # noqa: E402

from hil.bus.wire import Kind  # noqa: E402

NAME = "repro"
BODY = b"[" + b",".join([b"[[[[[[1]]]]]]"] * 4000) + b"]"
HELLO = packet(Kind.HELLO, json.dumps({"name": "evil", "segments": [""], "timed": False, "receive_own": False,
                                       "filters": None, "ring": False}).encode())


def attack(stop: threading.Event) -> None:
    while not stop.is_set():
        with socket.socket(socket.AF_UNIX) as sock:
            try:
                sock.connect(f"{RUN_DIR}/{NAME}.bus")
                sock.sendall(HELLO + packet(Kind.REQUEST, BODY) * 8)
                sock.shutdown(socket.SHUT_WR)
                while sock.recv(65536):
                    pass
            except OSError:
                pass


def round_trips(n: int = 300) -> list[float]:
    out = []
    with can.Bus(interface="hil", channel=NAME) as a, can.Bus(interface="hil", channel=NAME) as b:
        for _ in range(n):
            t0 = time.perf_counter()
            a.send(can.Message(arbitration_id=5, is_extended_id=False, data=b"x"))
            assert b.recv(timeout=5) is not None
            out.append(time.perf_counter() - t0)
            time.sleep(0.002)
    return out


def main() -> None:
    transport = sys.argv[1] if len(sys.argv) > 1 else "relay"
    server = start_bus_process(NAME, "--transport", transport, run_dir=Path(RUN_DIR))
    try:
        quiet = round_trips()
        stop = threading.Event()
        thread = threading.Thread(target=attack, args=(stop,), daemon=True)
        thread.start()
        loud = round_trips()
        stop.set()
        thread.join(5)
    finally:
        stop_process(server)
    for what, values in (("quiet", quiet), ("under attack", loud)):
        print(f"{transport} {what}: median {statistics.median(values) * 1e3:.2f} ms, max {max(values) * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
