"""System bench: the 4-axis SCARA in lock-step and paced time, on the ring transport and, as the
baseline measured in the same run, on the relay transport (the previous design).

    .venv/bin/python bench/system.py [--lockstep-seconds 3] [--paced-seconds 60] [--skip-paced]

Lock-step: the SCARA system file (hil/systems/scara.toml) with 1 axis (joint 1 driven, the others
braked) and with all 4, every node its own process, servos on holding position; it reports
emulated seconds per wall second (a) with the host waiting once for the whole stretch (the system
alone) and (b) with the host taking its instant every sample (k T + T/2) and logging 20 signals,
as the demo does; and the CPU seconds all processes spend per emulated second.
It then measures, in the same run, what ten bare Python activations per sample cost (bench/wake_floor.py):
ten timed processes, the system's count, that only wait for each sample in Python (``recv_until``) and
send one frame. It was the floor under the nodes' Python paths; the compiled node loops wait in C and run
below it.

Paced: the same 4-axis system with ``time_mode = "paced"`` (the bus clock is the wall clock),
measured from outside through python-can: an untimed listener records the bus-stamped SYNC and
every axis's RPDO1 (its per-sample command). Cycle jitter = |interval between consecutive SYNCs -
T| (median, p99, max). A sample is missed when some axis's RPDO1 does not arrive between its SYNC
and the next; the missed periods are also counted as runs of consecutive ones (a stall of the whole
system misses several in a row). The same paced run is repeated beside two CPU-bound processes. Before
the paced runs, the timer floor: how late a bare real-time loop (SCHED_FIFO where permitted, 1 ns timer
slack, the CPU idle request, hil.realtime's absolute sleep) wakes at 1 ms deadlines on this machine,
one pinned to each CPU, all at once: a wake-up later than a period is a sample the machine loses before
any node's work, so the paced run's missed samples cannot go below it.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import multiprocessing as mp
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can
import wake_floor

from hil import realtime
from hil.canopen.protocol import RPDO_BASES, FunctionCode
from hil.host.processes import Role
from hil.host.session import Host, HostError
from hil.host.system import System, TimeMode, load_system
from hil.rundir import scratch_run_dir

SYNC_COB = int(FunctionCode.SYNC)
FLOOR_PROCESSES = 10  # the 4-axis system's timed processes: 4 cards, 4 drives, the plant, SYNC
RPDO1_BASE = RPDO_BASES[0]


def variant(axes: int, mode: TimeMode, transport: str, tag: str) -> System:
    base = load_system("scara", name=f"bench{tag}{os.getpid()}")
    bus = dataclasses.replace(base.bus, transport=transport)
    return dataclasses.replace(base, axes=base.axes[:axes], time_mode=mode, bus=bus)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def lockstep_speed(axes: int, seconds: float, transport: str) -> tuple[float, float, dict[str, float]]:
    system = variant(axes, TimeMode.LOCKSTEP, transport, f"l{axes}{transport}")
    cpu: dict[str, float] = {}
    with Host.up(system) as host:
        assert host.launcher is not None
        host.servo_on()
        host.run(0.05)
        pids = {n.name: n.pid for n in host.launcher.nodes if n.pid}
        before = {name: cpu_seconds(pid) for name, pid in pids.items()}
        host_before = time.process_time()
        t0, e0 = time.perf_counter(), host.now()
        host.run_free(seconds)
        free = (host.now() - e0) / (time.perf_counter() - t0)
        emulated = host.now() - e0
        for name, pid in pids.items():
            role = name.rstrip("0123456789")
            cpu[role] = cpu.get(role, 0.0) + (cpu_seconds(pid) - before[name]) / emulated
        cpu["host"] = (time.process_time() - host_before) / emulated
        host.start_log()
        t0, e0 = time.perf_counter(), host.instant
        host.run(seconds)
        ticked = (host.instant - e0) / (time.perf_counter() - t0)
        host.stop_log()
    return free, ticked, cpu


def percentile(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(q * (len(s) - 1))))]


def _hog(stop: Any) -> None:
    while not stop.is_set():
        sum(range(10_000))


def servo_on(host: Host, system: System) -> None:
    """Servo on, paced: a stall of the VM at the start (longer than a drive's command timeout) trips its
    drive, as it would a real one; the drive's alarm is printed, the axes reset (CSA12 step 2) and the servo
    on tried once more. HostError when it still fails."""
    for attempt in (1, 2):
        try:  # seconds of wall time for a start beside a stalling VM; the handshake itself takes a few samples
            host.servo_on(timeout=10.0)
            return
        except HostError as e:
            drives = [n for n in host.launcher.nodes if n.role is Role.DRIVE] if host.launcher else []
            alarms = [line.strip() for n in drives for line in n.log_path.read_text(errors="replace").splitlines()
                      if "alarm" in line]
            cards = [host.card_status(a.axis) for a in system.axes]
            states = [(c.card_state, c.fault_bits, c.drive_state) for c in cards]
            print(f"{'':>8}servo on, attempt {attempt}: {e}; cards (state, faults, drive statusword): {states}; "
                  f"drive alarms: {alarms or 'none logged'}", flush=True)
            if attempt == 2:
                raise
            host.reset()


def paced_run(seconds: float, transport: str, hogs: int = 0, axes: int = 4) -> dict[str, Any]:
    system = variant(axes, TimeMode.PACED, transport, f"p{transport}{hogs}")
    period = system.sample_period
    nodes = [a.drive_node for a in system.axes]
    ctx = mp.get_context("fork")
    stop = ctx.Event()
    hog_procs = [ctx.Process(target=_hog, args=(stop,), daemon=True) for _ in range(hogs)]
    with Host.up(system, supervise=False) as host:
        servo_on(host, system)
        ids = [SYNC_COB, *(RPDO1_BASE + n for n in nodes)]
        listener = can.Bus(interface="hil", channel=system.bus.name, client_name="bench-listener",
                           can_filters=[{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids])
        for proc in hog_procs:
            proc.start()
        frames: list[tuple[float, int]] = []
        try:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                msg = listener.recv(timeout=0.1)
                if msg is not None:
                    frames.append((float(msg.timestamp), msg.arbitration_id))
        finally:
            stop.set()
            for proc in hog_procs:
                proc.join(5)
            listener.shutdown()
    syncs = [t for t, cob in frames if cob == SYNC_COB]
    jitter = [abs(b - a - period) for a, b in itertools.pairwise(syncs)]
    # a period k (between SYNC k and SYNC k+1) is missed when some axis's command did not arrive in it
    missed = 0
    seen: set[int] = set()
    counting = False
    streaks: list[tuple[float, int]] = []  # (start, length) of each run of consecutive missed periods
    streak = 0
    for t, cob in frames:
        if cob == SYNC_COB:
            if counting and len(seen) < len(nodes):
                missed += 1
                streak += 1
            elif streak:
                streaks.append((max(0.0, t - (streak + 1) * period - syncs[0]), streak))
                streak = 0
            seen = set()
            counting = True
        else:
            seen.add(cob)
    if streak:
        streaks.append((syncs[-1] - streak * period - syncs[0], streak))
    periods = max(0, len(syncs) - 1)
    return {"syncs": len(syncs), "periods": periods, "missed": missed, "streaks": streaks,
            "median_us": statistics.median(jitter) * 1e6 if jitter else float("nan"),
            "p99_us": percentile(jitter, 0.99) * 1e6 if jitter else float("nan"),
            "max_us": max(jitter) * 1e6 if jitter else float("nan"),
            "mean_period_us": (syncs[-1] - syncs[0]) / periods * 1e6 if periods else float("nan")}


@dataclasses.dataclass(frozen=True)
class TimerFloor:
    """How late a bare real-time loop on one CPU woke at 1 ms deadlines (us), and how often it was later
    than the paced target's max (500 us) and than a whole period (that CPU lost a sample by itself)."""

    cpu: int
    policy: str
    median_us: float
    p99_us: float
    max_us: float
    over_target: int
    over_period: int
    wakes: int


def _timer_floor(seconds: float, cpu: int, results: Any) -> None:
    """A bare real-time loop pinned to ``cpu``: SCHED_FIFO at the drive's priority where permitted, 1 ns
    timer slack, the CPU idle request, sleeping to 1 ms deadlines with hil.realtime's absolute sleep."""
    os.sched_setaffinity(0, {cpu})
    status = realtime.apply_realtime(realtime.Role.DRIVE)
    sleeper = realtime.AbsoluteSleeper()
    late = []
    t = time.monotonic_ns()
    for _ in range(round(seconds * 1000)):
        t += 1_000_000
        sleeper.until(t)
        late.append((time.monotonic_ns() - t) / 1e3)
    results.put((cpu, status.policy, late))


def timer_floor(seconds: float) -> list[TimerFloor]:
    """What this machine gives a paced node before any of its work, per CPU: one :func:`_timer_floor` per
    CPU, all at once (as the system's nodes run), each in a process of its own."""
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    procs = [ctx.Process(target=_timer_floor, args=(seconds, cpu, results)) for cpu in sorted(os.sched_getaffinity(0))]
    for proc in procs:
        proc.start()
    floors = []
    for _ in procs:
        cpu, policy, late = results.get(timeout=seconds + 60)
        floors.append(TimerFloor(cpu, policy, statistics.median(late), percentile(late, 0.99), max(late),
                                 sum(x > 500 for x in late), sum(x > 1000 for x in late), len(late)))
    for proc in procs:
        proc.join(10)
    return sorted(floors, key=lambda f: f.cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep-seconds", type=float, default=3.0, help="emulated seconds per lock-step measurement")
    ap.add_argument("--paced-seconds", type=float, default=60.0, help="wall seconds of each paced measurement")
    ap.add_argument("--skip-paced", action="store_true")
    ap.add_argument("--skip-baseline", action="store_true", help="measure the ring transport only")
    args = ap.parse_args()
    os.environ.setdefault("HIL_RUN_DIR", str(scratch_run_dir("hil-bench-")))
    load = os.getloadavg()
    print(f"System bench on {os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")
    transports = ["ring"] if args.skip_baseline else ["ring", "relay"]
    print("\nLock-step speed (emulated s per wall s; target for 4 axes: >= 5; CPU target <= 0.3 s per emulated s)")
    print(f"{'transport':>10} {'axes':>4} {'system alone':>13} {'host every sample + log':>24} "
          f"{'CPU s / emulated s':>19}")
    cpus: dict[str, dict[str, float]] = {}
    for transport in transports:
        for axes in (1, 4):
            free, ticked, cpu = lockstep_speed(axes, args.lockstep_seconds, transport)
            print(f"{transport:>10} {axes:>4} {free:>13.3f} {ticked:>24.3f} {sum(cpu.values()):>19.3f}", flush=True)
            if axes == 4:
                cpus[transport] = cpu
    for transport, cpu in cpus.items():
        print(f"CPU s per emulated s, 4 axes, system alone, {transport}: "
              + ", ".join(f"{role} {v:.3f}" for role, v in sorted(cpu.items(), key=lambda kv: -kv[1]))
              + f"; total {sum(cpu.values()):.3f}")
    floor_factor, floor_cpu = wake_floor.measure(FLOOR_PROCESSES, args.lockstep_seconds, 1e-3)
    print(f"Floor (bench/wake_floor.py, this run): {FLOOR_PROCESSES} timed Python processes that only wait and send "
          f"each sample: {floor_factor:.2f} x real time, {floor_cpu * FLOOR_PROCESSES / 1e-3:.3f} CPU s per emulated s "
          f"({floor_cpu * 1e6:.1f} us per activation): the nodes' Python paths cannot go below it, their compiled "
          "loops (waiting in C) can", flush=True)
    if args.skip_paced:
        return
    print(f"\nPaced mode, 4 axes, 1 kHz, {args.paced_seconds:g} s each "
          "(targets: 0 missed samples, SYNC jitter p99 <= 100 us, max <= 500 us)")
    floor_seconds = min(20.0, args.paced_seconds)
    print(f"Timer floor (this run, {floor_seconds:g} s): a bare loop per CPU, all at once, sleeping to 1 ms "
          "deadlines (hil.realtime): what the machine gives before any node's work", flush=True)
    for f in timer_floor(floor_seconds):
        print(f"{'':>8}CPU {f.cpu} ({f.policy}): late median {f.median_us:.1f} us, p99 {f.p99_us:.1f} us, "
              f"max {f.max_us:.1f} us; {f.over_target} of {f.wakes} wake-ups later than 500 us, "
              f"{f.over_period} later than a period", flush=True)
    runs = [("ring", 0), ("ring", 2)] + ([] if args.skip_baseline else [("relay", 0)])
    for transport, hogs in runs:
        beside = f"beside {hogs} CPU hogs" if hogs else "quiet"
        try:
            r = paced_run(args.paced_seconds, transport, hogs)
        except HostError as e:
            print(f"{transport:>6}, {beside:>20}: not run: {e}", flush=True)
            continue
        print(f"{transport:>6}, {beside:>20}: SYNCs {r['syncs']}, mean period {r['mean_period_us']:.1f} us; "
              f"jitter median {r['median_us']:.1f} us, p99 {r['p99_us']:.1f} us, max {r['max_us']:.1f} us; "
              f"missed samples {r['missed']} of {r['periods']}", flush=True)
        if r["streaks"]:  # a stall misses periods in a row; scattered single misses are a different cause
            longest = max(n for _, n in r["streaks"])
            first = ", ".join(f"{t:.3f}" for t, _ in r["streaks"][:5])
            print(f"{'':>30}in {len(r['streaks'])} runs of consecutive periods (the longest {longest}); "
                  f"the first at t = {first} s from the first SYNC", flush=True)


if __name__ == "__main__":
    main()
