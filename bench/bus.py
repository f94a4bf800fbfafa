"""Bus benchmark: the hil bus between processes against python-can's in-process virtual bus.

Prints, in one run: throughput (one sender -> one receiver, 8-byte frames) with lost and reordered
counts, ping-pong round trip (median, p99) and fan-out (one sender -> 8 receiver processes).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Any

import can

SEQ = struct.Struct("<Q")


def _hil(name: str, **kw: Any) -> can.BusABC:
    return can.Bus(interface="hil", channel=name, **kw)


def sender(make: Any, count: int, ready: Any, go: Any) -> None:
    bus = make()
    ready.wait()
    go.wait()
    msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
    data = msg.data
    for i in range(count):
        data[:] = SEQ.pack(i)
        bus.send(msg)
    bus.shutdown()


def receiver(make: Any, count: int, results: Any, ready: Any) -> None:
    bus = make()
    ready.wait()
    lost = reordered = 0
    expected = 0
    got = 0
    first = last = 0.0
    while got < count:
        msg = bus.recv(timeout=10)
        if msg is None:
            break
        if got == 0:
            first = time.perf_counter()
        (i,) = SEQ.unpack(msg.data)
        if i != expected:
            if i < expected:
                reordered += 1
            else:
                lost += i - expected
        expected = i + 1
        got += 1
    last = time.perf_counter()
    lost += count - got if got < count else 0
    results.put((got, lost, reordered, last - first))
    bus.shutdown()


def run_throughput(name: str, count: int, receivers: int) -> tuple[float, int, int]:
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(receivers + 1)
    go = ctx.Event()
    results = ctx.Queue()
    make = (lambda: _hil(name))
    procs = [ctx.Process(target=receiver, args=(make, count, results, ready)) for _ in range(receivers)]
    for p in procs:
        p.start()
    snd = ctx.Process(target=sender, args=(make, count, ready, go))
    snd.start()
    go.set()
    outs = [results.get(timeout=120) for _ in range(receivers)]
    snd.join(30)
    for p in procs:
        p.join(30)
    rate = min(got / max(dt, 1e-9) for got, _l, _r, dt in outs)
    return rate, sum(o[1] for o in outs), sum(o[2] for o in outs)


def run_virtual_throughput(count: int) -> tuple[float, int, int]:
    channel = f"bench-{os.getpid()}"
    rx = can.Bus(interface="virtual", channel=channel)
    tx = can.Bus(interface="virtual", channel=channel)
    out: list[tuple[int, int, int, float]] = []

    def rx_loop() -> None:
        class _Q:
            def put(self, item: Any) -> None:
                out.append(item)

        class _B:
            def wait(self) -> None:
                pass

        receiver(lambda: rx, count, _Q(), _B())

    t = threading.Thread(target=rx_loop)
    t.start()

    class _E:
        def wait(self) -> None:
            pass

    sender(lambda: tx, count, _E(), _E())
    t.join(60)
    got, lost, reordered, dt = out[0]
    return got / max(dt, 1e-9), lost, reordered


def echo(make: Any, rounds: int, ready: Any) -> None:
    bus = make()
    ready.wait()
    for _ in range(rounds):
        msg = bus.recv(timeout=10)
        if msg is None:
            break
        bus.send(can.Message(arbitration_id=0x201, is_extended_id=False, data=msg.data))
    bus.shutdown()


def run_pingpong(make: Any, rounds: int, threads: bool = False) -> tuple[float, float]:
    if threads:
        ready: Any = threading.Barrier(2)
        worker: Any = threading.Thread(target=echo, args=(make, rounds, ready))
    else:
        ctx = mp.get_context("fork")
        ready = ctx.Barrier(2)
        worker = ctx.Process(target=echo, args=(make, rounds, ready))
    worker.start()
    bus = make()
    ready.wait()
    time.sleep(0.2)
    samples = []
    msg = can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes(8))
    for _ in range(rounds):
        t0 = time.perf_counter()
        bus.send(msg)
        if bus.recv(timeout=10) is None:
            break
        samples.append(time.perf_counter() - t0)
    worker.join(30)
    bus.shutdown()
    samples.sort()
    return statistics.median(samples) * 1e6, samples[int(len(samples) * 0.99)] * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--rounds", type=int, default=10_000)
    parser.add_argument("--fanout", type=int, default=8)
    args = parser.parse_args()
    os.environ.setdefault("HIL_RUN_DIR", tempfile.mkdtemp(prefix="hil-bench-"))
    name = f"bench{os.getpid()}"
    server = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "bus", "serve", name],
                              stdout=subprocess.DEVNULL)
    try:
        for _ in range(100):
            try:
                _hil(name).shutdown()
                break
            except can.CanError:
                time.sleep(0.05)
        v_rate, v_lost, v_reord = run_virtual_throughput(args.frames)
        h_rate, h_lost, h_reord = run_throughput(name, args.frames, 1)
        print(f"throughput, 1 sender -> 1 receiver, {args.frames} 8-byte frames")
        print(f"  python-can virtual (2 threads, 1 process): {v_rate:10,.0f} frames/s  lost {v_lost} reordered {v_reord}")
        print(f"  hil bus (3 processes):                     {h_rate:10,.0f} frames/s  lost {h_lost} reordered {h_reord}"
              f"  ratio {h_rate / v_rate:.2f}x  (target >= 400,000 and >= 2.5x)")
        v_med, v_p99 = run_pingpong(lambda: can.Bus(interface="virtual", channel="pp"), args.rounds, threads=True)
        h_med, h_p99 = run_pingpong(lambda: _hil(name), args.rounds)
        print(f"ping-pong round trip, {args.rounds} rounds")
        print(f"  python-can virtual (threads): median {v_med:7.1f} us  p99 {v_p99:7.1f} us")
        print(f"  hil bus (processes):          median {h_med:7.1f} us  p99 {h_p99:7.1f} us  (target <= 20 / 40 us)")
        f_count = max(args.frames // 4, 10_000)
        f_rate, f_lost, f_reord = run_throughput(name, f_count, args.fanout)
        print(f"fan-out, 1 sender -> {args.fanout} receiver processes, {f_count} frames")
        print(f"  hil bus: {f_rate:10,.0f} frames/s per receiver  lost {f_lost} reordered {f_reord}"
              f"  (target >= 100,000)")
    finally:
        server.terminate()
        server.wait(10)


if __name__ == "__main__":
    main()
