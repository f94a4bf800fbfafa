"""Failure bench (issue 12): how fast each process kind's death is seen, and what follows.

    .venv/bin/python bench/failures.py [--repeat N]

For each kind (a card, a drive, the plant, the SYNC producer, the bus server) a fresh 2-axis
lock-step SCARA system (hil/systems/scara.toml, every node its own process, servos on) is started
with ``Host.up``, the process is killed with SIGKILL, and the bench measures:

* *seen*: wall ms from the kill to the supervisor's event for it (the launcher polls its processes);
* *reaction*: what the rest of the system does about it, in bus ms after the kill (deterministic in
  lock-step, so the figure is the design's, not the machine's): the drive's EMCY for a dead card
  (command timeout) or a dead SYNC producer (SYNC loss), the card's loss of OPERATION ENABLED for a
  dead drive, every drive's encoder EMCY for a dead plant; for the bus server, the wall ms until
  every node has exited (nothing is restarted without a bus);
* *back*: bus ms from the kill until a restarted card or drive has its axis enabled again
  (the host resets it and switches it on), or "-" where the policy does not restart.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from hil.rundir import scratch_run_dir  # noqa: E402

os.environ.setdefault("HIL_RUN_DIR", str(scratch_run_dir("hil-failures-")))

from hil.host.session import Host  # noqa: E402
from hil.host.system import System, load_system  # noqa: E402
from hil.servo_drive.alarms import Alarm  # noqa: E402

KINDS = ("card1", "drive1", "plant", "sync", "bus")


def two_axes(tag: str) -> System:
    base = load_system("scara", name=f"fail{tag}{os.getpid()}")
    return dataclasses.replace(base, axes=base.axes[:2])


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie has exited
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def seen_ms(host: Host, node: str, t_kill: float, timeout: float = 30.0) -> float | None:
    assert host.launcher is not None
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for event in list(host.launcher.events):
            if event.node == node and event.wall >= t_kill:
                return (event.wall - t_kill) * 1e3
        time.sleep(0.001)
    return None


def emcy_after(host: Host, node_id: int, t_bus: float, alarm: int | None = None) -> Callable[[], bool]:
    def seen() -> bool:
        watch = host.nodes.get(node_id)
        return watch is not None and any(e.time > t_bus and (alarm is None or e.alarm == alarm) for e in watch.emcys)
    return seen


def first_emcy(host: Host, node_id: int, t_bus: float) -> float:
    return min(e.time for e in host.nodes[node_id].emcys if e.time > t_bus)


def one(kind: str) -> tuple[float | None, float | None, float | None]:
    system = two_axes(kind[:4])
    with Host.up(system) as host:
        assert host.launcher is not None
        host.servo_on(timeout=5.0)
        host.run(0.05)
        node = host.launcher.node(kind)
        pid = node.pid
        assert pid is not None
        drive1 = system.axis(1).drive_node
        t_bus, t_wall = host.instant, time.time()
        os.kill(pid, signal.SIGKILL)
        if kind == "bus":
            end = time.monotonic() + 60
            while any(pid_alive(n.pid or 0) for n in host.launcher.nodes) and time.monotonic() < end:
                time.sleep(0.001)
            return seen_ms(host, "bus", t_wall), (time.time() - t_wall) * 1e3, None
        reaction: float | None = None
        if kind in ("card1", "sync"):
            host.run_until(emcy_after(host, drive1, t_bus), 2.0, f"the drive's EMCY after the {kind}'s death")
            reaction = (first_emcy(host, drive1, t_bus) - t_bus) * 1e3
        elif kind == "drive1":
            host.run_until(lambda: not host.servo_is_on(1), 2.0, "card 1 seeing its drive gone")
            reaction = (host.instant - t_bus) * 1e3
        elif kind == "plant":
            drives = [system.axis(a).drive_node for a in (1, 2)]
            host.run_until(lambda: all(emcy_after(host, d, t_bus, Alarm.ENCODER.number)() for d in drives), 2.0,
                           "every drive's encoder EMCY")
            reaction = (max(first_emcy(host, d, t_bus) for d in drives) - t_bus) * 1e3
        seen = seen_ms(host, kind, t_wall)
        back: float | None = None
        if kind in ("card1", "drive1"):
            host.run_until(lambda: node.restarts >= 1 and node.pid not in (None, pid) and pid_alive(node.pid or 0),
                           30.0, f"{kind} restarted", wall_timeout=120.0)
            host.run_until(lambda: not host.not_ready(), 30.0, "the system ready again", wall_timeout=120.0)
            host.reset([1])
            host.servo_on([1], timeout=5.0)
            back = (host.instant - t_bus) * 1e3
        return seen, reaction, back


def fmt(values: list[float | None]) -> str:
    got = [v for v in values if v is not None]
    if not got:
        return "-"
    return f"{statistics.median(got):.0f}" + (f" ({min(got):.0f}-{max(got):.0f})" if len(got) > 1 else "")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=1, help="systems per kind (median and range)")
    args = ap.parse_args()
    print(f"Failure bench on {os.cpu_count()} CPUs, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'killed':8s} {'seen (wall ms)':>16s} {'reaction (ms)':>18s} {'axis back (bus ms)':>20s}")
    for kind in KINDS:
        runs = [one(kind) for _ in range(args.repeat)]
        print(f"{kind:8s} {fmt([r[0] for r in runs]):>16s} {fmt([r[1] for r in runs]):>18s} "
              f"{fmt([r[2] for r in runs]):>20s}", flush=True)
    print("reaction: bus ms (EMCY / card's view) except for the bus server: wall ms until every node exited")


if __name__ == "__main__":
    main()
