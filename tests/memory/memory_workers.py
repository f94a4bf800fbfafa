"""Worker processes for the cross-process memory tests (run as a script, not collected by pytest).

    python memory_workers.py writer NAME SECONDS api|words
    python memory_workers.py reader NAME SECONDS checked|unchecked|group [WANT ...]
    python memory_workers.py echo NAME CARD SECONDS
    python memory_workers.py card NAME CARD SAMPLES
Each prints one JSON line with its counts when done.

The writer writes until the reader is done (the reader bumps card0.command.reset_request when it
has what it came for) and the reader reads until it has seen ``CHANGES`` changes and a non-zero
count of every WANT (torn, retries): conditions, not wall time. SECONDS only bounds a run that
never gets there (a broken protocol), which the test's assertions then report.
"""

from __future__ import annotations

import json
import sys
import time

from hil.memory import GlobalMemory
from hil.memory.records import RecordGroup

M32 = 0xFFFFFFFF
CHANGES = 200  #: record changes the reader waits to see


def record_for(k: int) -> dict[str, int]:
    """The record the writer stores for step k: every field derived from k (the invariant)."""
    k &= M32
    return {
        "position": (k if k < 0x80000000 else k - 0x100000000),
        "velocity": -(k & 0x3FFFFFFF),
        "sample_counter": k,
        "overrun_count": k ^ M32,
        "algorithm_crc": (k * 2654435761) & M32,
        "heartbeat": k & 0xFFFF,
    }


def consistent(position: int, velocity: int, sample_counter: int, overrun_count: int, algorithm_crc: int,
               heartbeat: int) -> bool:
    return record_for(sample_counter) == {
        "position": position, "velocity": velocity, "sample_counter": sample_counter,
        "overrun_count": overrun_count, "algorithm_crc": algorithm_crc, "heartbeat": heartbeat,
    }


def writer(name: str, seconds: float, mode: str) -> None:
    with GlobalMemory.open(name, side="card", card=0) as mem:
        st = mem.card(0).status
        stop = mem.card(0).command
        started = stop.reset_request
        raw_words = mem._w  # below the API: what a DSP's word stores do
        base = st.address
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end and stop.reset_request == started:
            for _ in range(100):
                k += 1
                if mode == "api":
                    st.write(**record_for(k))
                else:  # a 16-bit DSP storing the record one bus cycle at a time
                    data = st.encode(**record_for(k))
                    for i in range(0, len(data), 2):
                        raw_words[base + i // 2] = data[i] | data[i + 1] << 8
        print(json.dumps({"writes": k}), flush=True)


def reader(name: str, seconds: float, mode: str, want: list[str]) -> None:
    names = ("position", "velocity", "sample_counter", "overrun_count", "algorithm_crc", "heartbeat")
    with GlobalMemory.open(name, side="host") as mem:
        st = mem.card(0).status
        idx = [st.spec.index[n] for n in names]
        group = RecordGroup([st, mem.card(0).command])  # "group": the status as the first of two records
        counts = {"reads": 0, "torn": 0, "changes": 0, "retries": 0}
        last = st.read().sample_counter
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for _ in range(200):
                vals = st.values() if mode == "checked" else group.read() if mode == "group" else st.read_unchecked()
                sel = [vals[i] for i in idx]
                counts["reads"] += 1
                if not consistent(*sel):
                    counts["torn"] += 1
                if sel[2] != last:
                    counts["changes"] += 1
                    last = sel[2]
            counts["retries"] = st.retries
            if counts["changes"] >= CHANGES and all(counts[w] for w in want):
                break
        cmd = mem.card(0).command
        cmd.write(reset_request=(cmd.reset_request + 1) & 0xFFFF)  # the writer may stop
        print(json.dumps(counts), flush=True)


def echo(name: str, card: int, seconds: float) -> None:
    """Card side: answer every host mailbox message with the same value, code + 1."""
    with GlobalMemory.open(name, side="card", card=card) as mem:
        box = mem.card(card).mailbox
        box.send(0xFFFF)  # ready
        n = 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = box.wait(timeout=0.5)
            if msg is None:
                continue
            if msg.code == 0:
                break
            box.send(msg.code + 1, msg.arg, msg.value)
            n += 1
        print(json.dumps({"answered": n}), flush=True)


def card(name: str, n: int, samples: int) -> None:
    """A card: publish status, exchange entry and log entries; read every other card's entry."""
    with GlobalMemory.open(name, side="card", card=n) as mem:
        w = mem.card(n)
        seen: dict[int, int] = {}
        w.exchange.write(card_state="RUNNING")
        deadline = time.monotonic() + 20
        while any(e.card_state != 5 for e in mem.exchange_all()) and time.monotonic() < deadline:
            time.sleep(0.001)  # start together: every card has published once
        for k in range(1, samples + 1):
            w.status.write(position=1000 * n + k, sample_counter=k, card_state="RUNNING", algorithm_name=f"card{n}")
            w.exchange.write(position=1000 * n + k, velocity=n, sample_counter=k, card_state="RUNNING")
            w.log.append(sample_counter=k, position=1000 * n + k)
            for e_n, e in enumerate(mem.exchange_all()):
                seen[e_n] = max(seen.get(e_n, 0), e.sample_counter)
            time.sleep(0.001)
        while min(seen.values()) < samples and time.monotonic() < deadline:  # wait for the others' last sample
            for e_n, e in enumerate(mem.exchange_all()):
                seen[e_n] = max(seen.get(e_n, 0), e.sample_counter)
                assert e.position in (0, 1000 * e_n + e.sample_counter), e  # each entry is consistent
            time.sleep(0.001)
        print(json.dumps({"card": n, "seen": seen}), flush=True)


if __name__ == "__main__":
    role, name, *rest = sys.argv[1:]
    if role == "writer":
        writer(name, float(rest[0]), rest[1])
    elif role == "reader":
        reader(name, float(rest[0]), rest[1], rest[2:])
    elif role == "echo":
        echo(name, int(rest[0]), float(rest[1]))
    elif role == "card":
        card(name, int(rest[0]), int(rest[1]))
    else:
        raise SystemExit(f"unknown role {role}")
