"""Real, independently started processes sharing one memory: exchange, torn reads, doorbell."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.memory import GlobalMemory

sys.path.insert(0, str(Path(__file__).parent))
from memory_workers import CHANGES, record_for

WORKERS = str(Path(__file__).with_name("memory_workers.py"))
pytestmark = pytest.mark.slow


def result(proc: subprocess.Popen[bytes], timeout: float = 30) -> dict[str, int]:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err.decode()
    return json.loads(out.decode().strip().splitlines()[-1])  # type: ignore[no-any-return]


def start(processes: object, *args: str) -> subprocess.Popen[bytes]:
    return processes.python(WORKERS, *args, stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # type: ignore[attr-defined]


def test_cards_in_separate_processes_exchange_through_the_mapping(processes: object, mem_name: str) -> None:
    with GlobalMemory.create(mem_name, axes=3) as host:
        cards = [start(processes, "card", mem_name, str(n), "200") for n in range(3)]
        results = [result(p) for p in cards]
        for r in results:
            # every card read every other card's entries, up to the last sample
            assert r["seen"] == {"0": 200, "1": 200, "2": 200}, r
        for n in range(3):
            st = host.card(n).status.read()
            assert (st.position, st.sample_counter, st.phys.algorithm_name) == (1000 * n + 200, 200, f"card{n}")
            log = host.card(n).log.drain()
            assert len(log) + host.card(n).log.overruns == 200
            assert [e.position for e in log] == [1000 * n + k for k in range(1, len(log) + 1)]


def test_torn_reads_never_pass_the_protocol_and_do_tear_without_it(processes: object, mem_name: str) -> None:
    """A writer updates a multi-word record flat out; a reader checks the invariant until it saw CHANGES changes."""
    with GlobalMemory.create(mem_name, axes=1, side="tool") as mem:
        mem.card(0).status.write(**record_for(0))  # the invariant holds from the start
        w = start(processes, "writer", mem_name, "60", "api")
        r = result(start(processes, "reader", mem_name, "30", "checked"), timeout=60)
        result(w, timeout=60)
        assert r["changes"] >= CHANGES, r  # the reader really saw the writer move
        assert r["torn"] == 0, r

        w = start(processes, "writer", mem_name, "60", "api")
        bypass = result(start(processes, "reader", mem_name, "30", "unchecked", "torn"), timeout=60)
        result(w, timeout=60)
        assert bypass["torn"] > 0, bypass  # the check can fail: without the protocol, reads tear


@pytest.mark.parametrize("read", ["checked", "group"])
def test_word_by_word_writer_is_rejected_until_whole(processes: object, mem_name: str, read: str) -> None:
    """A 16-bit writer storing one word per cycle: the checksum rejects every half-written copy, read as the
    record (``checked``) or through a RecordGroup (``group``: one CRC over two records, the half-written
    copies retried through the record's own read)."""
    with GlobalMemory.create(mem_name, axes=1, side="tool") as mem:
        mem.card(0).status.write(**record_for(0))
        w = start(processes, "writer", mem_name, "60", "words")
        r = result(start(processes, "reader", mem_name, "30", read, "retries"), timeout=60)
        result(w, timeout=60)
        assert r["torn"] == 0, r
        assert r["retries"] > 0, r  # half-written copies were seen and refused
        assert r["changes"] >= CHANGES, r


@pytest.mark.parametrize("futex", ["futex", "polling-fallback"])
def test_doorbell_wakes_another_process(processes: object, mem_name: str, futex: str) -> None:
    env = dict(os.environ, HIL_NO_FUTEX="1") if futex != "futex" else None
    with GlobalMemory.create(mem_name, axes=2) as host:
        echo = processes.python(WORKERS, "echo", mem_name, "1", "20", stdout=subprocess.PIPE,  # type: ignore[attr-defined]
                                stderr=subprocess.PIPE, env=env)
        box = host.card(1).mailbox
        ready = box.wait(timeout=20)
        assert ready is not None and ready.code == 0xFFFF
        latencies = []
        for k in range(50):
            t0 = time.perf_counter()
            box.send(10, k, k * 3)
            reply = box.wait(timeout=5)
            latencies.append(time.perf_counter() - t0)
            assert reply is not None and (reply.code, reply.arg, reply.value) == (11, k, k * 3)
            time.sleep(0.002)
        box.send(0)  # stop
        assert result(echo)["answered"] == 50
        latencies.sort()
        assert latencies[len(latencies) // 2] < 0.05  # round trips well below any polling period


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_waiting_does_not_burn_a_core(processes: object, mem_name: str) -> None:
    with GlobalMemory.create(mem_name, axes=1) as host:
        echo = start(processes, "echo", mem_name, "0", "20")
        box = host.card(0).mailbox
        assert box.wait(timeout=20) is not None  # the echo process now sleeps in box.wait()
        before = _cpu_seconds(echo.pid)
        t0 = time.process_time()
        assert box.wait(timeout=1.0) is None  # we sleep too: nobody rings
        own = time.process_time() - t0
        used = _cpu_seconds(echo.pid) - before
        box.send(0)
        result(echo)
        assert own < 0.2, own
        assert used < 0.2, used  # a polling loop would have used ~1 s
