"""System bench: lock-step speed for 1 and 4 axes, paced-mode cycle jitter and missed samples.

    .venv/bin/python bench/system.py [--lockstep-seconds 3] [--paced-seconds 30] [--skip-paced]

Lock-step: the SCARA system file (hil/systems/scara.toml) with 1 axis (joint 1 driven, the others
braked) and with all 4, every node its own process, servos on holding position; it reports
emulated seconds per wall second (a) with the host waiting once for the whole stretch (the system
alone) and (b) with the host taking its instant every sample (k T + T/2) and logging 20 signals,
as the demo does.

Paced: the same 4-axis system with ``time_mode = "paced"`` (the bus clock is the wall clock); a
listener on the bus takes the SYNC frames the SYNC-producing card sends, stamped by the bus on
arrival. Cycle jitter = |interval between consecutive SYNCs - T| (median, p99, max); missed
samples = SYNC intervals longer than 1.5 T (counted in periods missed), and the cards' overrun
counters from their status blocks.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hil.host.host import Host
from hil.host.system import System, TimeMode, load_system


def variant(axes: int, mode: TimeMode, tag: str) -> System:
    base = load_system("scara", name=f"bench{tag}{os.getpid()}")
    return dataclasses.replace(base, axes=base.axes[:axes], time_mode=mode)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def lockstep_speed(axes: int, seconds: float, cpu: dict[str, float] | None = None) -> tuple[float, float]:
    system = variant(axes, TimeMode.LOCKSTEP, f"l{axes}")
    with Host.up(system) as host:
        assert host.launcher is not None
        host.servo_on()
        host.run(0.05)
        pids = {n.name: n.pid for n in host.launcher.nodes if n.pid}
        before = {name: cpu_seconds(pid) for name, pid in pids.items()}
        t0, e0 = time.perf_counter(), host.now()
        host.run_free(seconds)
        free = (host.now() - e0) / (time.perf_counter() - t0)
        if cpu is not None:
            emulated = host.now() - e0
            for name, pid in pids.items():
                role = name.rstrip("0123456789")
                cpu[role] = cpu.get(role, 0.0) + (cpu_seconds(pid) - before[name]) / emulated
        host.start_log()
        t0, e0 = time.perf_counter(), host.instant
        host.run(seconds)
        ticked = (host.instant - e0) / (time.perf_counter() - t0)
        host.stop_log()
    return free, ticked


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def paced_jitter(seconds: float, axes: int = 4) -> dict[str, float]:
    import can

    system = variant(axes, TimeMode.PACED, f"p{axes}")
    period = system.sample_period
    with Host.up(system, supervise=False) as host:
        host.servo_on()
        overruns0 = [host.card_status(a.axis).overrun_count for a in system.axes]
        counters0 = [host.card_status(a.axis).sample_counter for a in system.axes]
        stamps: list[float] = []
        listener = can.Bus(interface="hil", channel=system.bus.name, client_name="bench-sync",
                           can_filters=[{"can_id": 0x080, "can_mask": 0x7FF, "extended": False}])
        try:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                msg = listener.recv(timeout=0.1)
                if msg is not None and msg.arbitration_id == 0x080:
                    stamps.append(float(msg.timestamp))
        finally:
            listener.shutdown()
        now = [host.card_status(a.axis) for a in system.axes]
        overruns = sum(st.overrun_count - o for st, o in zip(now, overruns0, strict=True))
        samples = min(st.sample_counter - c for st, c in zip(now, counters0, strict=True))
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    jitter = [abs(g - period) for g in gaps]
    missed = sum(max(0, round(g / period) - 1) for g in gaps if g > 1.5 * period)
    return {"syncs": len(stamps), "median_us": statistics.median(jitter) * 1e6 if jitter else float("nan"),
            "p99_us": percentile(jitter, 0.99) * 1e6 if jitter else float("nan"),
            "max_us": max(jitter) * 1e6 if jitter else float("nan"), "missed": missed,
            "card_overruns": overruns, "card_samples": samples, "seconds": stamps[-1] - stamps[0] if stamps else 0.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep-seconds", type=float, default=3.0, help="emulated seconds per lock-step measurement")
    ap.add_argument("--paced-seconds", type=float, default=30.0, help="wall seconds of the paced measurement")
    ap.add_argument("--paced-axes", type=int, default=4)
    ap.add_argument("--skip-paced", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("HIL_RUN_DIR", tempfile.mkdtemp(prefix="hil-bench-"))
    load = os.getloadavg()
    print(f"System bench on {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    print("\nLock-step speed (emulated s per wall s; target for 4 axes: >= 5)")
    print(f"{'axes':>4} {'system alone':>13} {'host every sample + log':>24}")
    cpu: dict[str, float] = {}
    for axes in (1, 4):
        free, ticked = lockstep_speed(axes, args.lockstep_seconds, cpu if axes == 4 else None)
        print(f"{axes:>4} {free:>13.3f} {ticked:>24.3f}", flush=True)
    print("CPU seconds per emulated second, 4 axes, system alone (all processes of a role together): "
          + ", ".join(f"{role} {v:.2f}" for role, v in sorted(cpu.items(), key=lambda kv: -kv[1]))
          + f"; total {sum(cpu.values()):.2f} on {os.cpu_count()} CPUs")
    if args.skip_paced:
        return
    print(f"\nPaced mode, {args.paced_axes} axes, 1 kHz, {args.paced_seconds:g} s (target: p99 <= 100 us, 0 missed)")
    r = paced_jitter(args.paced_seconds, args.paced_axes)
    print(f"SYNCs {r['syncs']} over {r['seconds']:.2f} s; jitter median {r['median_us']:.0f} us, "
          f"p99 {r['p99_us']:.0f} us, max {r['max_us']:.0f} us; missed samples {r['missed']}; "
          f"card overruns {r['card_overruns']} in {r['card_samples']} samples")


if __name__ == "__main__":
    main()
