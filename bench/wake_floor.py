"""Wake floor: what one lock-step activation of a Python process costs with no node logic at all.

    .venv/bin/python bench/wake_floor.py [--seconds 3] [--counts 1,4,10] [--period 0.001]

N timed processes on one lock-step bus (the ring transport), each doing only what every node's loop
does: wait until the next instant, 1 ms apart by default (``recv_until``), send one frame nobody
receives, repeat. N = 10 is the 4-axis SCARA system's count of timed processes (4 cards, 4 drives,
the plant, SYNC), each woken once per sample as they are.

It prints, per N, the real-time factor (emulated s per wall s), the CPU of one activation (user +
system, from getrusage after the first instant, so start-up is not in it) and the CPU seconds per
emulated second of all N. What the system's nodes spend above this floor is their own work; the
floor bounds the system: with ten activations per sample, ten floors are CPU that no change inside
a node can remove. The CPUs' idle latency is held at 0 us meanwhile, as the launcher holds it while a
system runs (hil.realtime.CpuIdleRequest; ``HIL_CPU_IDLE=sleep`` measures without). ``--period 125e-6
--counts 6`` is the UNIQ system's 8 kHz part (3 amplifiers and 3 cards, each woken every card period).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can
from bus import start_server

from hil.bus.client import control
from hil.realtime import CpuIdleRequest

NOBODY = [{"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False}]  # accepts only an id nobody sends


def _client(name: str, index: int, seconds: float, period: float, ready: Any, results: Any) -> None:
    bus = can.Bus(interface="hil", channel=name, timed=True, can_filters=NOBODY, client_name=f"floor{index}")
    msg = can.Message(arbitration_id=0x100 + index, data=bytes(8), is_extended_id=False)
    ready.release()
    k, start = 1, None
    while k * period <= seconds:
        while bus.recv_until(k * period) is not None:
            pass
        bus.send(msg)
        if start is None:
            start = resource.getrusage(resource.RUSAGE_SELF)
        k += 1
    end = resource.getrusage(resource.RUSAGE_SELF)
    assert start is not None
    results.put((end.ru_utime - start.ru_utime + end.ru_stime - start.ru_stime) / (k - 2))
    bus.shutdown()


def measure(count: int, seconds: float, period: float) -> tuple[float, float]:
    """(real-time factor, CPU s per activation) of ``count`` bare timed clients."""
    name = f"floor{count}x{os.getpid()}"
    idle = CpuIdleRequest()  # as the launcher holds it while a system runs ([supervise] cpu_idle = "poll")
    idle.hold()
    server = start_server(name, "ring", hold=True)
    ctx = mp.get_context("fork")
    ready, results = ctx.Semaphore(0), ctx.Queue()
    procs = [ctx.Process(target=_client, args=(name, i, seconds, period, ready, results)) for i in range(count)]
    try:
        for p in procs:
            p.start()
        for _ in procs:
            if not ready.acquire(timeout=60):
                raise SystemExit("a client did not join the bus")
        time.sleep(0.2)  # each has sent its join and waits for the clock
        t0 = time.perf_counter()
        with control(name) as ctl:
            ctl.request("release")
        per_activation = [results.get(timeout=600) for _ in procs]
        wall = time.perf_counter() - t0
        for p in procs:
            p.join(30)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
        server.terminate()
        server.wait(10)
        idle.release()
    return seconds / wall, sum(per_activation) / len(per_activation)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=3.0, help="emulated seconds per measurement")
    parser.add_argument("--counts", default="1,4,10", help="numbers of timed processes, comma-separated")
    parser.add_argument("--period", type=float, default=1e-3, help="s between a process's wake-ups")
    args = parser.parse_args()
    print(f"Wake floor on {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}: N timed processes that "
          f"only wait for the next instant ({args.period * 1e6:g} us apart) and send one frame")
    print("  N  real-time factor  CPU us per activation  CPU s per emulated s (all N)")
    for count in (int(c) for c in args.counts.split(",")):
        factor, cpu = measure(count, args.seconds, args.period)
        print(f"{count:3d}  {factor:15.2f}x  {cpu * 1e6:21.1f}  {cpu * count / args.period:28.3f}", flush=True)


if __name__ == "__main__":
    main()
