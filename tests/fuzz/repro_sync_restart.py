"""Reproducer (issue 12, found by tests/fuzz/test_kill.py): in a lock-step system on the ring transport,
after a SIGKILL of the SYNC producer and its restart by the supervisor, no SYNC reaches any node.

    .venv/bin/python tests/fuzz/repro_sync_restart.py [ring|relay]

Prints the SYNCs an untimed listener sees in 10 ms before the kill and in 0.5 s of bus time after the
restart. Seen: ring 10 before, 0 after (the restarted producer's own stats say sent=2455,
send_failures=0; the cards count sync_losses, the drives trip their command timeout); relay 10 before,
258 after. The fix belongs in the ring transport (hil/bus/ring.py / hil/bus/ring_hosting.py: the slot or
clock state a SIGKILLed timed client leaves to its successor) or hil/sync_producer.py (where its schedule
starts after a restart). Not collected by pytest (no test_ prefix).
"""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]
os.environ["HIL_RUN_DIR"] = tempfile.mkdtemp(prefix="hil-repro-")

import can  # noqa: E402
from support import pid_alive, wait_for  # noqa: E402

from hil.host.session import Host  # noqa: E402
from hil.host.system import load_system  # noqa: E402


def drain(bus: can.BusABC) -> int:
    n = 0
    while bus.recv(timeout=0) is not None:
        n += 1
    return n


def main() -> None:
    transport = sys.argv[1] if len(sys.argv) > 1 else "ring"
    base = load_system("scara", name=f"repro{os.getpid()}")
    system = dataclasses.replace(base, axes=base.axes[:2], bus=dataclasses.replace(base.bus, transport=transport))
    with Host.up(system) as host:
        assert host.launcher is not None
        host.servo_on(timeout=5)
        with can.Bus(interface="hil", channel=system.bus.name, client_name="repro-listener",
                     can_filters=[{"can_id": 0x080, "can_mask": 0x7FF, "extended": False}]) as listener:
            host.run(0.01)
            before = drain(listener)
            sync = host.launcher.node("sync")
            pid = sync.pid
            assert pid is not None
            os.kill(pid, signal.SIGKILL)
            wait_for(lambda: not pid_alive(pid), 10, "the SYNC producer dying")
            host.run_until(lambda: sync.restarts >= 1, 10, "its restart", wall_timeout=60)
            drain(listener)
            host.run(0.5)
            after = drain(listener)
    print(f"{transport}: SYNCs in 10 ms before the kill {before}, in 0.5 s after the restart {after}")


if __name__ == "__main__":
    main()
