"""Global-memory figures: bus cycles, typed access, consistent reads under a writer, doorbell latency.

    .venv/bin/python bench/memory.py [--seconds S] [--wakeups N]

Also the global-memory work of one joint card's sample (the calls of ``JointCard.sample()``: 4
command reads, 3 exchange reads, status, exchange and log writes), against its figure before the
records got generated writers (:data:`CARD_SAMPLE_BASELINE_US`).

Targets (issue 3, 2-core machine): >= 5,000,000 raw word operations/s, >= 1,000,000 consistent
block reads/s through the typed API, doorbell wake-up p99 <= 100 us between processes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from collections.abc import Callable

from hil.memory import GlobalMemory, remove

#: the card sample's memory work before the generated record writers (same harness, load 0.0)
CARD_SAMPLE_BASELINE_US = 71.0


def bench_card_sample(mem: GlobalMemory, samples: int = 5000) -> dict[str, float]:
    """µs of one card's per-sample memory calls, every record changed by its writer in between
    (the host's commands and the other cards' exchange change every sample in a moving system)."""
    cards = [GlobalMemory.open(mem.name, side="card", card=n) for n in range(mem.axes)]
    try:
        me = cards[0]
        commands = [me.card(n).command for n in range(mem.axes)]
        others = [me.card(n).exchange for n in range(1, mem.axes)]
        writers = [cards[n].card(n).exchange for n in range(1, mem.axes)]
        host_commands = [mem.card(n).command for n in range(mem.axes)]
        status, exchange, ring, host_ring = me.card(0).status, me.card(0).exchange, me.card(0).log, mem.card(0).log
        best = float("inf")
        for _ in range(5):
            spent = 0.0
            for k in range(samples // 5):
                for i, w in enumerate(writers):
                    w.overwrite(sample_counter=k, position=k + i, velocity=k, card_state=5)
                for i, c in enumerate(host_commands):
                    c.write(setpoint_position=k + i, setpoint_velocity=i)
                t0 = time.perf_counter()
                snaps = [c.read() for c in commands]
                own = snaps[0]
                for e in others:
                    e.read()
                status.overwrite(card_state=5, fault_bits=0, drive_state=0x1237, download_error=0, position=k,
                                 velocity=-k, dac_code=100, adc_code=-100, encoder_count=k & 0xFFFF, cycles_used=1234,
                                 sample_counter=k, overrun_count=0, heartbeat=k & 0xFFFF, algorithm_version=1,
                                 algorithm_crc=0x12345678, algorithm_name=b"pid")
                exchange.overwrite(sample_counter=k, position=k, velocity=-k, card_state=5)
                ring.append(sample_counter=k, position=k, setpoint_position=own.setpoint_position, velocity=-k,
                            dac_code=100, adc_code=-100)
                spent += time.perf_counter() - t0
                if k % 64 == 63:
                    host_ring.drain()
            best = min(best, spent / (samples // 5))
    finally:
        for c in cards:
            c.close()
    return {"card sample: memory work per sample (us)": best * 1e6,
            f"  the same before the generated record writers (us, baseline {CARD_SAMPLE_BASELINE_US:g})":
                CARD_SAMPLE_BASELINE_US}


def rate(fn: Callable[[int], None], seconds: float) -> float:
    """Operations per second of ``fn(n)`` (n operations): the median over batches of ~50 ms."""
    n = 1000
    while True:  # calibrate
        t0 = time.perf_counter()
        fn(n)
        dt = time.perf_counter() - t0
        if dt > 0.05:
            break
        n *= 4
    rates = []
    end = time.monotonic() + seconds
    while time.monotonic() < end or len(rates) < 3:
        t0 = time.perf_counter()
        fn(n)
        rates.append(n / (time.perf_counter() - t0))
    return statistics.median(rates)


def bench_cycles(mem: GlobalMemory, seconds: float) -> dict[str, float]:
    rd, wr = mem.read_word, mem.write_word
    words = mem._w

    def raw_read(n: int) -> None:
        for _ in range(n // 8):
            rd(0x1000); rd(0x1001); rd(0x1002); rd(0x1003); rd(0x1004); rd(0x1005); rd(0x1006); rd(0x1007)  # noqa: E702

    def raw_write(n: int) -> None:
        for i in range(n // 8):
            v = i & 0xFFFF
            wr(0x1000, v); wr(0x1001, v); wr(0x1002, v); wr(0x1003, v); wr(0x1004, v); wr(0x1005, v); wr(0x1006, v); wr(0x1007, v)  # noqa: E501, E702

    def raw_read_words(n: int) -> None:
        for _ in range(n // 256):
            mem.read_words(0x1000, 256)

    def mv_read(n: int) -> None:
        for _ in range(n // 8):
            words[0x1000]; words[0x1001]; words[0x1002]; words[0x1003]; words[0x1004]; words[0x1005]; words[0x1006]; words[0x1007]  # noqa: E501, E702

    hdr = mem.header
    cmd = mem.card(0).command

    def typed_plain_read(n: int) -> None:
        for _ in range(n):
            hdr.host_heartbeat  # noqa: B018

    def typed_plain_write(n: int) -> None:
        # host_heartbeat is declared but not implemented: the first write logs a warning (silenced
        # in main), the rest pay only the check
        for i in range(n):
            hdr.host_heartbeat = i & 0xFFFF

    def typed_record_read(n: int) -> None:
        for _ in range(n):
            cmd.setpoint_position  # noqa: B018

    def typed_record_write(n: int) -> None:
        for i in range(n):
            cmd.setpoint_position = i

    return {
        "raw word reads/s (read_word)": rate(raw_read, seconds),
        "raw word writes/s (write_word)": rate(raw_write, seconds),
        "raw word reads/s (read_words, 256 per call)": rate(raw_read_words, seconds),
        "memoryview word reads/s (no checks, reference)": rate(mv_read, seconds),
        "typed plain field reads/s (header.host_heartbeat)": rate(typed_plain_read, seconds),
        "typed plain field writes/s": rate(typed_plain_write, seconds),
        "typed record field reads/s (command.setpoint_position, consistent)": rate(typed_record_read, seconds),
        "typed record field writes/s (read-modify-write, checksummed)": rate(typed_record_write, seconds),
    }


def writer(name: str, seconds: float, period: float) -> None:
    """Card 0 writing its status: flat out (period 0) or once per period, like a card's sample."""
    with GlobalMemory.open(name, side="card", card=0) as mem:
        st = mem.card(0).status
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            for _ in range(1 if period else 200):
                k += 1
                st.write(position=k, velocity=-k, sample_counter=k)
            if period:
                time.sleep(period)
        print(json.dumps({"writes": k}), flush=True)


def echo(name: str, count: int, spin: float) -> None:
    """Card 0: wake on each host message, record the one-way latency, answer."""
    with GlobalMemory.open(name, side="card", card=0) as mem:
        box = mem.card(0).mailbox
        box.send(1)  # ready
        lat: list[float] = []
        while len(lat) < count:
            msg = box.wait(timeout=5, spin=spin)
            if msg is None:
                break
            now = time.perf_counter_ns()
            lat.append(((now - msg.value) & 0xFFFFFFFF) / 1e3)
            box.send(2, 0, time.perf_counter_ns() & 0xFFFFFFFF)
        print(json.dumps({"latencies_us": lat}), flush=True)


def bench_consistent(mem: GlobalMemory, seconds: float, period: float) -> dict[str, float]:
    st = mem.card(0).status
    proc = subprocess.Popen([sys.executable, __file__, "--role", "writer", "--name", mem.name,
                             "--seconds", str(2 * seconds + 1), "--period", str(period)], stdout=subprocess.PIPE)
    try:
        time.sleep(0.3)
        read = st.read

        def snap(n: int) -> None:
            for _ in range(n):
                read()

        checked = st.read_fresh

        def tup(n: int) -> None:  # the path of a changed record: copy, CRC, unpack, wrap, every time
            for _ in range(n):
                checked()

        retries0 = st.retries
        seq0 = st.seq
        r_snap = rate(snap, seconds / 2)
        r_tup = rate(tup, seconds / 2)
        seq1 = st.seq
        out, _ = proc.communicate(timeout=3 * seconds + 10)
        writes = json.loads(out)["writes"]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    how = "writer flat out" if period == 0 else f"writer every {period * 1e3:g} ms"
    return {
        f"consistent block reads/s, status.read() -> snapshot ({how})": r_snap,
        f"consistent block reads/s, every copy CRC-checked (no unchanged-copy shortcut) ({how})": r_tup,
        f"  retried copies during those reads ({how})": float(st.retries - retries0),
        f"  writer record writes/s meanwhile ({how})": writes / (2 * seconds + 1),
        f"  record changes seen by the reader ({how})": float(seq1 - seq0),
    }


def bench_doorbell(mem: GlobalMemory, count: int, spin: float = 0.0) -> dict[str, float]:
    proc = subprocess.Popen([sys.executable, __file__, "--role", "echo", "--name", mem.name,
                             "--count", str(count), "--spin", str(spin)], stdout=subprocess.PIPE)
    try:
        box = mem.card(0).mailbox
        if box.wait(timeout=20) is None:
            raise RuntimeError("echo process did not start")
        back: list[float] = []
        rtt: list[float] = []
        for _ in range(count):
            t0 = time.perf_counter_ns()
            box.send(1, 0, t0 & 0xFFFFFFFF)
            msg = box.wait(timeout=5, spin=spin)
            t1 = time.perf_counter_ns()
            if msg is None:
                raise RuntimeError("no answer from echo process")
            back.append(((t1 - msg.value) & 0xFFFFFFFF) / 1e3)
            rtt.append((t1 - t0) / 1e3)
            time.sleep(0.0005)  # let both sides go back to sleep in the kernel
        out, _ = proc.communicate(timeout=30)
        there = json.loads(out)["latencies_us"]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

    def pct(xs: list[float], p: float) -> float:
        xs = sorted(xs)
        return xs[min(len(xs) - 1, int(p * len(xs)))]

    wake = there + back
    tag = "" if spin == 0 else f" [spin {spin * 1e3:g} ms before sleeping]"
    return {
        f"doorbell wake-up latency median (us){tag}": statistics.median(wake),
        f"doorbell wake-up latency p99 (us){tag}": pct(wake, 0.99),
        f"  host->card (waiter idle >= 0.5 ms) median (us){tag}": statistics.median(there),
        f"  host->card p99 (us){tag}": pct(there, 0.99),
        f"  card->host (waiter just asleep) median (us){tag}": statistics.median(back),
        f"  card->host p99 (us){tag}": pct(back, 0.99),
        f"doorbell wake-up latency max (us){tag}": max(wake),
        f"doorbell round trip median (us){tag}": statistics.median(rtt),
        f"wake-ups measured{tag}": float(len(wake)),
    }


def main() -> int:
    logging.getLogger("hil.memory").setLevel(logging.ERROR)  # the not-implemented host_heartbeat's warning
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--seconds", type=float, default=1.0, help="per figure")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON too")
    ap.add_argument("--wakeups", type=int, default=2000)
    ap.add_argument("--role", choices=["writer", "echo"], help=argparse.SUPPRESS)
    ap.add_argument("--name", help=argparse.SUPPRESS)
    ap.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--period", type=float, default=0.0, help=argparse.SUPPRESS)
    ap.add_argument("--spin", type=float, default=0.0, metavar="S",
                    help="also measure waiters that poll for S seconds before sleeping (burns a core meanwhile)")
    args = ap.parse_args()
    if args.role == "writer":
        writer(args.name, args.seconds, args.period)
        return 0
    if args.role == "echo":
        echo(args.name, args.count, args.spin)
        return 0
    name = f"bench-{os.getpid()}"
    try:
        with GlobalMemory.create(name, axes=4) as mem:
            figures = {}
            figures.update(bench_card_sample(mem))
            figures.update(bench_cycles(mem, args.seconds))
            figures.update(bench_consistent(mem, args.seconds, 0.0))
            figures.update(bench_consistent(mem, args.seconds, 0.001))
            figures.update(bench_doorbell(mem, args.wakeups))
            if args.spin > 0:
                figures.update(bench_doorbell(mem, args.wakeups, spin=args.spin))
    finally:
        remove(name)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"global memory bench ({os.cpu_count()} CPUs, Python {sys.version.split()[0]}, "
          f"load average {load:.2f} at the end; other load on the machine lowers every figure)")
    for key, value in figures.items():
        text = f"{value:,.1f}" if "(us)" in key else f"{value:,.0f}"
        print(f"  {key:<80} {text:>12}")
    targets = [
        ("raw word reads/s (read_word)", 5e6, ">="),
        ("raw word writes/s (write_word)", 5e6, ">="),
        ("consistent block reads/s, status.read() -> snapshot (writer flat out)", 1e6, ">="),
        ("consistent block reads/s, status.read() -> snapshot (writer every 1 ms)", 1e6, ">="),
        ("doorbell wake-up latency p99 (us)", 100.0, "<="),
    ]
    if args.json:
        print(json.dumps(figures))
    print("targets:")
    for key, target, op in targets:
        v = figures[key]
        ok = v >= target if op == ">=" else v <= target
        print(f"  {'met ' if ok else 'MISS'} {key} {op} {target:,.0f} (measured {v:,.1f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
