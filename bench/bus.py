"""Bus benchmark: the hil bus between processes, against python-can's in-process virtual bus.

Prints, in one run, for the ring transport (shared-memory rings; with the compiled accelerator and
on the pure-Python path) and the relay transport (every frame through the bus process: the
previous design, as the baseline), beside python-can's own virtual bus: throughput (one sender
process -> one receiver process, 8-byte frames) with lost and reordered counts, ping-pong round
trip (median, p99), fan-out (one sender -> N receiver processes), and the per-frame CPU cost of
the pieces on the path.

    python bench/bus.py [--frames 200000] [--rounds 10000] [--fanout 8]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time
import timeit
from collections.abc import Callable
from typing import Any

import can

from hil.rundir import scratch_run_dir

SEQ = struct.Struct("<Q")
BusMaker = Callable[[], can.BusABC]


class HilMaker:
    """Picklable bus factory for the child processes."""

    def __init__(self, name: str) -> None:
        self.name = name

    def __call__(self) -> can.BusABC:
        return can.Bus(interface="hil", channel=self.name)


def send_numbered(bus: can.BusABC, count: int) -> None:
    msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
    for i in range(count):
        msg.data[:] = SEQ.pack(i)
        bus.send(msg)


def receive_numbered(bus: can.BusABC, count: int) -> tuple[int, int, int, float]:
    """(received, lost, reordered, seconds from first to last frame)."""
    lost = reordered = got = expected = 0
    first = 0.0
    while got < count:
        msg = bus.recv(timeout=10)
        if msg is None:
            break
        if got == 0:
            first = time.perf_counter()
        (i,) = SEQ.unpack(msg.data)
        if i < expected:
            reordered += 1
        elif i > expected:
            lost += i - expected
        expected = max(expected, i + 1)
        got += 1
    return got, lost + (count - got), reordered, time.perf_counter() - first


def _sender_process(make: BusMaker, count: int, ready: Any) -> None:
    bus = make()
    ready.wait()
    send_numbered(bus, count)
    bus.shutdown()


def _receiver_process(make: BusMaker, count: int, ready: Any, results: Any) -> None:
    bus = make()
    ready.wait()
    results.put(receive_numbered(bus, count))
    bus.shutdown()


def hil_throughput(make: BusMaker, count: int, receivers: int) -> tuple[float, int, int]:
    ctx = mp.get_context("fork")
    ready, results = ctx.Barrier(receivers + 1), ctx.Queue()
    procs = [ctx.Process(target=_receiver_process, args=(make, count, ready, results)) for _ in range(receivers)]
    procs.append(ctx.Process(target=_sender_process, args=(make, count, ready)))
    for proc in procs:
        proc.start()
    outs = [results.get(timeout=300) for _ in range(receivers)]
    for proc in procs:
        proc.join(30)
    return min(got / dt for got, _, _, dt in outs), sum(o[1] for o in outs), sum(o[2] for o in outs)


def virtual_throughput(count: int) -> tuple[float, int, int]:
    channel = f"bench-{os.getpid()}"
    rx, tx = can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    out: list[tuple[int, int, int, float]] = []
    thread = threading.Thread(target=lambda: out.append(receive_numbered(rx, count)))
    thread.start()
    send_numbered(tx, count)
    thread.join(120)
    rx.shutdown()
    tx.shutdown()
    got, lost, reordered, dt = out[0]
    return got / dt, lost, reordered


def _echo(make: BusMaker, rounds: int, ready: Any) -> None:
    bus = make()
    ready.wait()
    reply = can.Message(arbitration_id=0x201, is_extended_id=False, data=bytes(8))
    for _ in range(rounds):
        if bus.recv(timeout=10) is None:
            break
        bus.send(reply)
    bus.shutdown()


def pingpong(make: BusMaker, rounds: int, threads: bool) -> tuple[float, float]:
    if threads:
        ready: Any = threading.Barrier(2)
        worker: Any = threading.Thread(target=_echo, args=(make, rounds, ready))
    else:
        ctx = mp.get_context("fork")
        ready = ctx.Barrier(2)
        worker = ctx.Process(target=_echo, args=(make, rounds, ready))
    worker.start()
    bus = make()
    ready.wait()
    time.sleep(0.2)
    msg = can.Message(arbitration_id=0x200, is_extended_id=False, data=bytes(8))
    samples = []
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


def component_costs() -> list[tuple[str, float]]:
    """Per-frame CPU cost (us) of each piece a frame passes through, measured in this process."""
    from hil.bus import wire

    msg = can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8))
    packet = wire.encode_frame(msg)
    a, b = socket.socketpair()
    a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 22)
    b.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    n = 20_000

    def syscall() -> None:
        for _ in range(n // 500):
            for _ in range(500):
                a.send(packet)
            left = len(packet) * 500
            while left:
                left -= len(b.recv(1 << 20))

    costs = [
        ("can.Message(...) construction", timeit.timeit(
            lambda: can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(8)), number=n) / n),
        ("hil encode (flags + header pack)", timeit.timeit(lambda: wire.encode_frame(msg), number=n) / n),
        ("hil decode (header unpack + Message fill)", timeit.timeit(
            lambda: wire.decode_frame(0, 8, 0x100, 0, packet[26:], "x"), number=n) / n),
        ("one Unix-socket send + its share of a batched recv", timeit.timeit(syscall, number=1) / n),
    ]
    a.close()
    b.close()
    return [(name, seconds * 1e6) for name, seconds in costs]


def start_server(name: str, transport: str, hold: bool = False) -> subprocess.Popen[bytes]:
    """``hil bus serve NAME`` (lock-step with its clock held when ``hold``), once a client can join it."""
    mode = ["--mode", "lockstep", "--hold"] if hold else []
    server = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "bus", "serve", name, "--transport", transport,
                               *mode], stdout=subprocess.DEVNULL)
    for _ in range(200):
        try:
            HilMaker(name)().shutdown()
            return server
        except can.CanError:
            time.sleep(0.05)
    server.kill()
    raise SystemExit(f"bus {name} did not start")


def measure_hil(transport: str, args: argparse.Namespace, fanout: bool) -> dict[str, Any]:
    name = f"bench{transport}{os.getpid()}"
    server = start_server(name, transport)
    make = HilMaker(name)
    try:
        rate, lost, reordered = hil_throughput(make, args.frames, 1)
        med, p99 = pingpong(make, args.rounds, False)
        out: dict[str, Any] = {"rate": rate, "lost": lost, "reordered": reordered, "median": med, "p99": p99}
        if fanout:
            f_count = max(args.frames // 4, 10_000)
            out["fanout"] = hil_throughput(make, f_count, args.fanout)
            out["fanout_count"] = f_count
        return out
    finally:
        server.terminate()
        server.wait(10)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=200_000)
    parser.add_argument("--rounds", type=int, default=10_000)
    parser.add_argument("--fanout", type=int, default=8)
    parser.add_argument("--variant", choices=["all", "pure"], default="all", help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.environ.setdefault("HIL_RUN_DIR", str(scratch_run_dir("hil-bench-")))
    if args.variant == "pure":  # run by the parent with HIL_PURE_PYTHON=1: prints one JSON line
        print(json.dumps(measure_hil("ring", args, fanout=False)))
        return
    from hil import futex

    print(f"load average before the run: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; "
          f"compiled accelerator: {'yes' if futex.native is not None else 'no (the pure-Python path)'}")
    v_rate, v_lost, v_reord = virtual_throughput(args.frames)
    v_med, v_p99 = pingpong(lambda: can.Bus(interface="virtual", channel=f"pp-{os.getpid()}"), args.rounds, True)
    ring = measure_hil("ring", args, fanout=True)
    relay = measure_hil("relay", args, fanout=True)
    pure_run = subprocess.run([sys.executable, __file__, "--variant", "pure", "--frames", str(args.frames),
                               "--rounds", str(args.rounds)], capture_output=True, text=True,
                              env={**os.environ, "HIL_PURE_PYTHON": "1"}, timeout=600)
    pure = json.loads(pure_run.stdout.strip().splitlines()[-1]) if pure_run.returncode == 0 else None

    print(f"\nthroughput, 1 sender process -> 1 receiver process, {args.frames:,} 8-byte frames, through python-can")
    print(f"  python-can virtual (2 threads, 1 process): {v_rate:10,.0f} frames/s  lost {v_lost}  reordered {v_reord}")
    rows = [("hil ring (compiled accelerator)", ring), ("hil ring (pure Python)", pure),
            ("hil relay (the previous design)", relay)]
    for label, r in rows:
        if r is None:
            print(f"  {label:41s}: failed: {pure_run.stderr.strip()[-300:]}")
            continue
        print(f"  {label:41s}: {r['rate']:10,.0f} frames/s  lost {r['lost']}  reordered {r['reordered']}  "
              f"= {r['rate'] / v_rate:.2f}x virtual")
    print("  target: >= 400,000 frames/s, 0 lost")
    print(f"\nping-pong round trip through python-can, {args.rounds:,} rounds")
    print(f"  python-can virtual (2 threads):            median {v_med:7.1f} us  p99 {v_p99:7.1f} us")
    for label, r in rows:
        if r is not None:
            print(f"  {label:41s}: median {r['median']:7.1f} us  p99 {r['p99']:7.1f} us")
    print("  target: median <= 20 us, p99 <= 40 us")
    print(f"\nfan-out, 1 sender -> {args.fanout} receiver processes")
    for label, r in rows:
        if r is not None and "fanout" in r:
            f_rate, f_lost, f_reord = r["fanout"]
            print(f"  {label:41s}: {f_rate:10,.0f} frames/s per receiver ({r['fanout_count']:,} frames)  "
                  f"lost {f_lost}  reordered {f_reord}")
    print("  target: >= 100,000 frames/s per receiver, 0 lost")
    print("\nper-frame CPU cost of the pieces (this process):")
    for piece, micros in component_costs():
        print(f"  {piece:52s} {micros:6.2f} us")


if __name__ == "__main__":
    main()
