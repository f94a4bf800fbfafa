"""Soak bench (issue 12): the paced 4-axis SCARA for 30 minutes (10 with --short), servos on.

    .venv/bin/python bench/soak.py [--short | --seconds S] [--hold] [--transport ring|relay]

The system is hil/systems/scara.toml with ``time_mode = "paced"`` (the bus clock is the wall clock),
started by ``Host.up`` as bench/system.py does, every node its own process. The host switches the servos
on and then follows a trajectory (each axis 0.2 rad out and back, one move every few seconds) or, with
``--hold``, holds position.

Measured:

* RSS and open file descriptors of every process (the host, the bus server, plant, drives, cards, the
  SYNC producer) from /proc at the start (after servo-on) and at the end. RSS in two parts: private
  (``RssAnon``: the heap, where a leak shows) and shared (``RssShmem`` + ``RssFile``: the pages of the
  bus's rings, the global memory and the libraries this process has touched so far). A process's shared
  part grows as it touches more of a fixed-size mapping (the host writes into every receiver's ring at
  wherever its head is), up to that mapping's size, and costs the machine nothing more;
* frames lost: frames a node sent that did not reach a receiver. The bus never drops a frame (a full
  ring holds its sender back), so a loss shows as an overrun or an error: those reported to an untimed
  python-can listener on SYNC and every axis's RPDO1 (its per-sample command), and every client's rx/tx
  errors and overrun flag in the bus's ``info``;
* missed samples (issue 10's real-time figure, not a loss: the frame was never sent in time): a period
  (SYNC k to SYNC k+1) in which some axis's RPDO1 did not arrive, and SYNCs missing from a gap of more
  than 1.5 periods between bus-stamped SYNCs.

Verdict (printed): PASS when 0 frames are lost, and per process the private RSS grew by at most
``--rss-bound`` MiB (default 5) and the fd count did not grow (``--fd-bound``, default 0). The missed
samples are printed beside it; ``--strict`` fails on any of them too.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from hil.rundir import scratch_run_dir  # noqa: E402

os.environ.setdefault("HIL_RUN_DIR", str(scratch_run_dir("hil-soak-")))

import can  # noqa: E402

from hil.canopen.node import FunctionCode  # noqa: E402
from hil.canopen.pdo import RPDO_BASES  # noqa: E402
from hil.host.session import Host, HostError  # noqa: E402
from hil.host.system import System, TimeMode, load_system  # noqa: E402

SYNC_COB = int(FunctionCode.SYNC)
RPDO1_BASE = RPDO_BASES[0]
MIB = 1024 * 1024


def soak_system(transport: str) -> System:
    base = load_system("scara", name=f"soak{os.getpid()}")
    return dataclasses.replace(base, time_mode=TimeMode.PACED, bus=dataclasses.replace(base.bus, transport=transport))


def rss_bytes(pid: int, fields: tuple[str, ...] = ("VmRSS",)) -> int | None:
    """The sum of ``fields`` (kB lines of /proc/PID/status) in bytes, or None if the process is gone."""
    try:
        lines = Path(f"/proc/{pid}/status").read_text().splitlines()
    except OSError:
        return None
    values = {k: int(v.split()[0]) * 1024 for k, _, v in (line.partition(":") for line in lines) if k in fields}
    return sum(values.values()) if len(values) == len(fields) else None


def private_rss(pid: int) -> int | None:
    return rss_bytes(pid, ("RssAnon",))


def shared_rss(pid: int) -> int | None:
    return rss_bytes(pid, ("RssShmem", "RssFile"))


def shared_mapped(pid: int) -> int | None:
    """Bytes of the shared mappings (the bus's rings, the global memory) of a process: what its shared
    RSS can grow to."""
    try:
        lines = Path(f"/proc/{pid}/maps").read_text().splitlines()
    except OSError:
        return None
    total = 0
    for line in lines:
        span, perms = line.split()[:2]
        if "s" in perms:
            lo, hi = (int(x, 16) for x in span.split("-"))
            total += hi - lo
    return total


def fd_count(pid: int) -> int | None:
    try:
        return len(os.listdir(f"/proc/{pid}/fd"))
    except OSError:
        return None


def snapshot(pids: dict[str, int]) -> dict[str, tuple[int | None, int | None, int | None]]:
    return {name: (private_rss(pid), shared_rss(pid), fd_count(pid)) for name, pid in pids.items()}


@dataclasses.dataclass
class Listener:
    """Counts SYNCs and per-axis RPDO1s in each period, on its own thread (an untimed python-can client)."""

    bus: can.BusABC
    nodes: list[int]
    period: float
    syncs: int = 0
    lost_samples: int = 0  # periods without every axis's RPDO1 (missed samples, not lost frames)
    missing_syncs: int = 0
    errors: list[str] = dataclasses.field(default_factory=list)

    def __post_init__(self) -> None:
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.run, name="soak-listener", daemon=True)

    def run(self) -> None:
        wanted = {RPDO1_BASE + n for n in self.nodes}
        seen: set[int] = set()
        last_sync: float | None = None
        try:
            while not self.stop.is_set():
                msg = self.bus.recv(timeout=0.1)
                if msg is None:
                    continue
                if msg.is_error_frame:
                    self.errors.append(f"error frame at {msg.timestamp:.6f}")
                    continue
                if msg.arbitration_id == SYNC_COB:
                    if last_sync is not None:
                        if seen != wanted:
                            self.lost_samples += 1
                        gap = msg.timestamp - last_sync
                        if gap > 1.5 * self.period:
                            self.missing_syncs += round(gap / self.period) - 1
                    seen = set()
                    last_sync = msg.timestamp
                    self.syncs += 1
                elif msg.arbitration_id in wanted:
                    seen.add(msg.arbitration_id)
        except can.CanError as exc:  # an overrun or the bus going away: the listener lost frames
            self.errors.append(f"listener: {exc}")


def bus_problems(system: System) -> list[str]:
    with can.Bus(interface="hil", channel=system.bus.name, control_only=True) as ctl:
        info = ctl.request("info")  # type: ignore[attr-defined]
    out = []
    for c in info.get("clients", []):
        for key in ("rx_errors", "tx_errors"):
            if c.get(key):
                out.append(f"{c['name']}: {key} {c[key]}")
        if c.get("overrun") or c.get("busoff"):
            out.append(f"{c['name']}: overrun {c.get('overrun')} busoff {c.get('busoff')}")
    return out


@dataclasses.dataclass
class Exercise:
    moves: int = 0
    #: a drive that faulted (a real-time deadline missed: a loaded machine) reset and switched on again
    recoveries: list[str] = dataclasses.field(default_factory=list)


def recover(host: Host, axes: list[int], why: HostError, log: Exercise) -> None:
    """A move refused because some axis is not servo on: its drive faulted (RPDO or SYNC deadline, shaft
    state lost) on a machine too loaded for 1 kHz; reset it and switch it on again, as an operator would."""
    faulted = [a for a in axes if host.drive_faulted(a)]
    log.recoveries.append(f"{time.strftime('%H:%M:%S')} axes {faulted}: {why}")
    host.reset(faulted or axes)
    host.run(0.05)
    host.servo_on(timeout=10.0)


def exercise(host: Host, axes: list[int], end: float, hold: bool) -> Exercise:
    """Until ``end`` (monotonic): hold, or move every axis 0.2 rad out and back."""
    log = Exercise()
    if hold:
        while time.monotonic() < end:
            time.sleep(min(1.0, max(0.0, end - time.monotonic())))
        return log
    home = {a: host.position(a) for a in axes}
    away = {}
    for a in axes:  # 0.2 (rad or m) towards the far end of the joint's range, or 40 % of a shorter range
        lim = host.limits[a]
        far = lim.upper if lim.upper - home[a] >= home[a] - lim.lower else lim.lower
        away[a] = home[a] + max(-0.2, min(0.2, 0.4 * (far - home[a])))
    while time.monotonic() < end - 3.0:
        try:
            host.move(away if log.moves % 2 == 0 else home, settle=0.5)
            log.moves += 1
        except HostError as exc:
            try:
                recover(host, axes, exc, log)
            except HostError as again:  # not back yet: try again at the next move
                log.recoveries.append(f"{time.strftime('%H:%M:%S')} recovery failed: {again}")
                time.sleep(1.0)
    while time.monotonic() < end:
        time.sleep(min(1.0, max(0.0, end - time.monotonic())))
    return log


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--seconds", type=float, default=1800.0, help="wall seconds (default 1800)")
    ap.add_argument("--short", action="store_true", help="10 minutes")
    ap.add_argument("--hold", action="store_true", help="hold position instead of following a trajectory")
    ap.add_argument("--transport", default="ring", choices=["ring", "relay"])
    ap.add_argument("--rss-bound", type=float, default=5.0, help="MiB of RSS growth allowed per process")
    ap.add_argument("--fd-bound", type=int, default=0, help="open fds of growth allowed per process")
    ap.add_argument("--strict", action="store_true", help="fail on a missed sample too (real time, issue 10)")
    args = ap.parse_args()
    seconds = 600.0 if args.short else args.seconds
    system = soak_system(args.transport)
    nodes = [a.drive_node for a in system.axes]
    axes = list(range(1, len(system.axes) + 1))
    load = os.getloadavg()
    print(f"Soak: {system.name}, {len(axes)} axes, paced, {args.transport} transport, {seconds:g} s, "
          f"{'holding' if args.hold else 'following a trajectory'}; load average {load[0]:.2f}", flush=True)
    with Host.up(system, supervise=False) as host:
        assert host.launcher is not None
        try:
            host.servo_on(timeout=10.0)  # bus seconds; generous: the machine may be loaded
        except HostError as exc:
            faulted = [a for a in axes if host.drive_faulted(a)]
            print(f"verdict: FAIL: {exc} (drives in FAULT: axes {faulted}; logs in {os.environ['HIL_RUN_DIR']}; "
                  f"load average {os.getloadavg()[0]:.2f}: paced 1 kHz needs a quiet machine)")
            return 1
        pids = {n.name: n.pid for n in host.launcher.nodes if n.pid}
        pids["host"] = os.getpid()
        listener_bus = can.Bus(interface="hil", channel=system.bus.name, client_name="soak-listener",
                               can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False}
                                            for i in (SYNC_COB, *(RPDO1_BASE + n for n in nodes))])
        listener = Listener(listener_bus, nodes, system.sample_period)
        try:
            listener.thread.start()
            time.sleep(1.0)  # let the listener's first period start before the baseline
            start = snapshot(pids)
            t0 = time.monotonic()
            done = exercise(host, axes, t0 + seconds, args.hold)
            elapsed = time.monotonic() - t0
            end = snapshot(pids)
            mapped = shared_mapped(os.getpid())
            dead = [name for name, pid in pids.items() if rss_bytes(pid) is None]
            problems = bus_problems(system)
        finally:
            listener.stop.set()
            listener.thread.join(5)
            listener_bus.shutdown()
    print(f"{elapsed:.0f} s, {done.moves} moves, {listener.syncs} SYNCs seen; drives faulted and recovered "
          f"{len(done.recoveries)} times{': ' + '; '.join(done.recoveries[:3]) if done.recoveries else ''}")
    print(f"{'process':>10} {'private RSS MiB':>16} {'growth':>8} {'shared RSS MiB':>15} {'growth':>8} "
          f"{'fds start':>10} {'fds end':>8}")
    worst: list[str] = []
    for name in pids:
        (r0, s0, f0), (r1, s1, f1) = start[name], end[name]
        growth = (r1 - r0) / MIB if r0 is not None and r1 is not None else float("nan")
        shared_growth = (s1 - s0) / MIB if s0 is not None and s1 is not None else float("nan")
        fd_growth = f1 - f0 if f0 is not None and f1 is not None else None
        print(f"{name:>10} {_mib(r0) + ' -> ' + _mib(r1):>16} {growth:>8.2f} {_mib(s0) + ' -> ' + _mib(s1):>15} "
              f"{shared_growth:>8.2f} {f0!s:>10} {f1!s:>8}")
        if not growth <= args.rss_bound:
            worst.append(f"{name} private RSS +{growth:.2f} MiB")
        if fd_growth is None or fd_growth > args.fd_bound:
            worst.append(f"{name} fds {f0} -> {f1}")
    lost = len(listener.errors) + len(problems)
    print(f"frames lost: {lost} (listener errors {listener.errors[:5]}; bus reports {problems[:10]})")
    missed = listener.lost_samples + listener.missing_syncs
    print(f"missed samples: {missed} of {max(0, listener.syncs - 1)} periods (an axis's RPDO1 not between two "
          f"SYNCs {listener.lost_samples}, SYNCs missing {listener.missing_syncs}; load average "
          f"{os.getloadavg()[0]:.2f})")
    failures = [*worst, *(f"{n} died" for n in dead)]
    if lost:
        failures.append(f"{lost} losses (errors or overruns) reported")
    if args.strict and missed:
        failures.append(f"{missed} missed samples")
    print(f"shared RSS is bounded by the shared mappings' size (the bus's rings, the global memory): the host "
          f"maps {_mib(mapped)} MiB of them")
    bound = (f"bound: 0 lost{', 0 missed' if args.strict else ''}, private RSS growth <= {args.rss_bound:g} MiB and "
             f"fd growth <= {args.fd_bound} per process")
    print(f"verdict: {'PASS' if not failures else 'FAIL: ' + '; '.join(failures)} ({bound})")
    return 0 if not failures else 1


def _mib(value: Any) -> str:
    return "-" if value is None else f"{value / MIB:.2f}"


if __name__ == "__main__":
    sys.exit(main())
