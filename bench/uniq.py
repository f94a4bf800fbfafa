"""UNIQ bench: the seed 002 system (hil/systems/uniq.toml) in lock-step, every node its own process, with the
8 kHz inner loop: per axis an amplifier (``hil amp``) and a UNIQ card (``hil uniq``) exchanging frames every
125 µs, the plant at 1 ms, SYNC.

    .venv/bin/python bench/uniq.py [--seconds 1.0] [--axes 3] [--torque 100]

It starts the system (each card in current control with ``--torque`` N*m in its dual-port RAM, so the
amplifiers switch and the arm moves), lets ``--seconds`` of bus time run, and prints the real-time factor
(emulated seconds per wall second) and the CPU seconds every role spends per emulated second (user +
system time from /proc), with the load average before and after: on this shared machine the figures
depend on what else runs. Last, the floor in the same run (bench/wake_floor.py): as many processes
as the 8 kHz part has (an amplifier and a card per axis) that only wait every card period and send.

``--paced SECONDS`` then runs the same system with ``time_mode = "paced"`` (the bus clock is the wall
clock) for that many wall seconds, once with the compiled 8 kHz loops (hil/uniq/_fast.c) and once on
their Python paths (``HIL_PURE_PYTHON=hil.uniq._fast`` in the nodes), and prints per role the CPU
seconds per wall second and, from the nodes' closing lines, the share of amplifier periods with no
command from the card in time (``missed_commands``), and the cards' late and missed periods.
``--paced-axes`` (default 1) and ``--no-vme`` choose the system.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import wake_floor

from hil.amplifier import CARD_SAMPLE_PERIOD
from hil.bus.client import control
from hil.host.launcher import Launcher, LaunchError
from hil.host.system import System, TimeMode, load_system
from hil.memory import DriveMode
from hil.uniq.params import TORQUE_LSB


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wakeups(pid: int) -> int:
    """Times the process went to sleep and was woken again (its voluntary context switches, Linux /proc):
    its activations."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("voluntary_ctxt_switches:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def bus_now(name: str) -> float:
    with control(name, timeout=5.0) as bus:
        return float(bus.request("info")["now_ns"]) / 1e9


def system_of(axes: int) -> System:
    base = load_system("uniq", name=f"benchuniq{axes}x{os.getpid()}")
    vme = base.vme and dataclasses.replace(base.vme, kp=base.vme.kp[:axes], kd=base.vme.kd[:axes])  # its axes' gains
    return dataclasses.replace(base, axes=base.axes[:axes], vme=vme)


def run(axes: int, seconds: float, torque: float) -> tuple[float, dict[str, float], dict[str, float], float]:
    """(real-time factor, CPU s and activations per emulated s by role, emulated s measured)."""
    system = system_of(axes)
    launcher = Launcher(system, with_cards=True)
    try:
        launcher.start(release=False)
        for ax in system.axes:
            launcher.memory.card(ax.card).dpram.write(torque_command=round(torque / TORQUE_LSB),
                                                      drive_mode=DriveMode.CURRENT)
        launcher.release()
        launcher.wait_ready()
        pids = {n.name: n.pid for n in launcher.nodes if n.pid}
        before = {name: cpu_seconds(pid) for name, pid in pids.items()}
        woken = {name: wakeups(pid) for name, pid in pids.items()}
        e0, t0 = bus_now(system.bus.name), time.perf_counter()
        while (now := bus_now(system.bus.name)) - e0 < seconds:
            time.sleep(0.05)
        wall = time.perf_counter() - t0
        emulated = now - e0
        cpu: dict[str, float] = {}
        wakes: dict[str, float] = {}
        for name, pid in pids.items():
            role = name.rstrip("0123456789")
            cpu[role] = cpu.get(role, 0.0) + (cpu_seconds(pid) - before[name]) / emulated
            wakes[role] = wakes.get(role, 0.0) + (wakeups(pid) - woken[name]) / emulated
    finally:
        launcher.stop()
    for node in launcher.nodes:  # a run that measured leaves no node logs behind (a failed one keeps them)
        node.log_path.unlink(missing_ok=True)
    return emulated / wall, cpu, wakes, emulated


def closing_counters(text: str, prefix: str) -> dict[str, int]:
    """The counters of a node's closing line (``amp axis 1: periods=... missed=...``), the first of each name."""
    found: dict[str, int] = {}
    for line in text.splitlines():
        if line.startswith(prefix):
            for key, value in re.findall(r"(\w+)=(\d+)\b", line):
                found.setdefault(key, int(value))
    return found


def paced(axes: int, seconds: float, torque: float, vme: bool, python: bool) -> tuple[dict[str, float],
                                                                                          dict[str, int]]:
    """(CPU s per wall s by role, the amplifiers' and cards' closing counters summed) of a paced run."""
    base = system_of(axes)
    system = dataclasses.replace(base, time_mode=TimeMode.PACED, vme=base.vme if vme else None,
                                 name=f"{base.name}p{int(python)}")
    saved = os.environ.get("HIL_PURE_PYTHON")
    if python:
        os.environ["HIL_PURE_PYTHON"] = "hil.uniq._fast"
    launcher = Launcher(system, with_cards=True)
    counters: dict[str, int] = {}
    try:
        launcher.start()
        for ax in system.axes:
            launcher.memory.card(ax.card).dpram.write(torque_command=round(torque / TORQUE_LSB),
                                                      drive_mode=DriveMode.CURRENT)
        pids = {n.name: n.pid for n in launcher.nodes if n.pid}
        before = {name: cpu_seconds(pid) for name, pid in pids.items()}
        t0 = time.perf_counter()
        time.sleep(seconds)
        wall = time.perf_counter() - t0
        cpu: dict[str, float] = {}
        for name, pid in pids.items():
            role = name.rstrip("0123456789")
            cpu[role] = cpu.get(role, 0.0) + (cpu_seconds(pid) - before[name]) / wall
    finally:
        launcher.stop()
        if saved is None:
            os.environ.pop("HIL_PURE_PYTHON", None)
        else:
            os.environ["HIL_PURE_PYTHON"] = saved
    for node in launcher.nodes:
        if node.name.startswith(("amp", "uniq")) and node.log_path.exists():
            prefix = f"amp axis {node.name[3:]}" if node.name.startswith("amp") else f"uniq card axis {node.name[4:]}"
            for key, value in closing_counters(node.log_path.read_text(errors="replace"), prefix).items():
                role_key = f"{node.name.rstrip('0123456789')}.{key}"
                counters[role_key] = counters.get(role_key, 0) + value
        node.log_path.unlink(missing_ok=True)
    return cpu, counters


def print_paced(args: argparse.Namespace) -> None:
    vme = "with the VME cage" if not args.no_vme else "without the VME cage"
    print(f"\nUNIQ paced, {args.paced_axes} axes {vme}, {args.paced:g} wall s each (load average "
          f"{os.getloadavg()[0]:.1f} before)")
    print(f"  {'loops':>9} {'CPU s per s: amp':>17} {'uniq':>6} {'others':>7}  {'amp periods':>11} "
          f"{'no command in time':>19} {'compiled':>9}  {'card periods':>12} {'late':>6} {'missed':>6} "
          f"{'compiled':>9}")
    for python in (False, True):
        try:
            cpu, c = paced(args.paced_axes, args.paced, args.torque, not args.no_vme, python)
        except LaunchError as e:  # e.g. a node starved while it starts, by the real-time ones already running
            print(f"  {'Python' if python else 'compiled':>9} did not start: {str(e).splitlines()[0]}", flush=True)
            continue
        others = sum(v for role, v in cpu.items() if role not in ("amp", "uniq"))
        periods, samples = c.get("amp.periods", 0), c.get("uniq.samples", 0)
        print(f"  {'Python' if python else 'compiled':>9} {cpu.get('amp', 0.0):>17.3f} {cpu.get('uniq', 0.0):>6.3f} "
              f"{others:>7.3f}  {periods:>11,} {c.get('amp.missed_commands', 0) / max(1, periods):>18.1%} "
              f"{c.get('amp.compiled', 0) / max(1, periods):>9.0%}  {samples:>12,} {c.get('uniq.late', 0):>6,} "
              f"{c.get('uniq.missed', 0):>6,} {c.get('uniq.compiled', 0) / max(1, samples):>9.0%}", flush=True)
    print("  (the counts include the start, before the measured seconds; a command is in time when it reaches "
          "the amplifier before its next period)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=1.0, help="bus seconds to measure over")
    parser.add_argument("--axes", type=int, default=3, choices=(1, 2, 3))
    parser.add_argument("--torque", type=float, default=100.0, help="dual-port torque command, N*m at the joint")
    parser.add_argument("--paced", type=float, default=0.0, metavar="SECONDS",
                        help="then run paced for SECONDS of wall time, compiled and on the Python paths (0: not)")
    parser.add_argument("--paced-axes", type=int, default=1, choices=(1, 2, 3))
    parser.add_argument("--no-vme", action="store_true", help="the paced runs without the VME cage")
    args = parser.parse_args()
    load0 = os.getloadavg()[0]
    rtf, cpu, wakes, emulated = run(args.axes, args.seconds, args.torque)
    load1 = os.getloadavg()[0]
    total = sum(cpu.values())
    per = ", ".join(f"{role} {value:.2f}" for role, value in sorted(cpu.items(), key=lambda kv: -kv[1]))
    print(f"UNIQ lock-step, {args.axes} axes, 8 kHz inner loop, {emulated:.2f} emulated s "
          f"(load average {load0:.1f} before, {load1:.1f} after, {os.cpu_count()} CPUs)")
    print(f"  real-time factor      {rtf:.3f} x")
    print(f"  CPU s per emulated s  {total:.2f} ({per})")
    samples = round(args.axes / CARD_SAMPLE_PERIOD)  # card periods of all axes per emulated second
    print(f"  per card period and axis: amplifier {cpu.get('amp', 0.0) / samples * 1e6:.0f} us, "
          f"card {cpu.get('uniq', 0.0) / samples * 1e6:.0f} us of CPU")
    print(f"  activations per emulated s  {sum(wakes.values()):,.0f}; by role: CPU s and activations per "
          f"emulated s, CPU us per activation")
    for role, value in sorted(cpu.items(), key=lambda kv: -kv[1]):
        n = wakes.get(role, 0.0)
        print(f"    {role:16} {value:6.2f} {n:9,.0f} {value / n * 1e6 if n else 0.0:6.0f}")
    fast = ("amp", "uniq")  # the 8 kHz roles (their loops compiled: hil/uniq/_fast.c)
    slow = {role: value for role, value in cpu.items() if role not in fast and role != "bus"}
    slow_wakes = sum(wakes.get(role, 0.0) for role in slow)
    fast_wakes = sum(wakes.get(role, 0.0) for role in fast)
    print(f"  what limits it: the 1 ms nodes (the VME modules, plant, SYNC) {sum(slow.values()):.2f} CPU-s per "
          f"emulated s at {sum(slow.values()) / slow_wakes * 1e6 if slow_wakes else 0.0:.0f} us per activation, "
          f"the VME modules one after another in each ms (docs/uniq.md, \"Cost\"); the 8 kHz nodes "
          f"{sum(cpu.get(r, 0.0) for r in fast):.2f} CPU-s at "
          f"{sum(cpu.get(r, 0.0) for r in fast) / fast_wakes * 1e6 if fast_wakes else 0.0:.0f} us")
    bare = 2 * args.axes  # an amplifier and a card per axis, each woken every card period
    factor, per_activation = wake_floor.measure(bare, min(args.seconds, 0.5), CARD_SAMPLE_PERIOD)
    print(f"  floor (bench/wake_floor.py, this run): {bare} processes that only wait every card period and send "
          f"one frame: {factor:.2f} x real time, {per_activation * bare / CARD_SAMPLE_PERIOD:.2f} CPU s per emulated "
          f"s ({per_activation * 1e6:.1f} us per activation), before any model or the 1 ms nodes")
    if args.paced > 0:
        print_paced(args)


if __name__ == "__main__":
    main()
