"""The SYNC producer (hil sync) as a real process: exact k T stamps and the SYNC counter on a
lock-step bus, its period on a paced bus, and whole lock-step systems with it that stay bit-identical."""

from __future__ import annotations

import itertools
import os
import signal
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from hil.canopen.node import FunctionCode
from hil.host import Host
from hil.host.processes import Role
from hil.host.system import load_system

SYNC = int(FunctionCode.SYNC)
QUANTUM_NS = 10_000  # the bus's default lock-step frame latency
SCARA = Path(__file__).parents[2] / "hil" / "systems" / "scara.toml"


def wait_client(name: str, prefix: str, timeout: float = 30.0) -> None:
    with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(str(c["name"]).startswith(prefix) for c in ctl.request("info")["clients"] if c["segments"]):
                return
            time.sleep(0.02)
    raise TimeoutError(f"no client {prefix}* joined bus {name} within {timeout} s")


def syncs_of(bus: can.BusABC, count: int, timeout: float = 30.0) -> list[can.Message]:
    got: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while len(got) < count and time.monotonic() < deadline:
        msg = bus.recv(timeout=0.1)
        if msg is not None and msg.arbitration_id == SYNC:
            got.append(msg)
    return got


def test_lockstep_sync_at_exactly_k_t_with_its_counter(start_bus: Callable[..., str], processes: Any) -> None:
    name = start_bus("--mode", "lockstep", "--hold")
    with can.Bus(interface="hil", channel=name, client_name="listener") as listener:
        proc = processes.hil("sync", "--can", f"hil:{name}", "--period", "0.002", "--counter", "4",
                             "--duration", "0.1", stdout=-1, stderr=-1)
        wait_client(name, f"sync-{proc.pid}")
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            assert ctl.request("release")["ok"]
        frames = syncs_of(listener, 50)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert [round(float(m.timestamp) * 1e9) for m in frames] == [k * 2_000_000 + QUANTUM_NS for k in range(1, 51)]
    assert [bytes(m.data) for m in frames] == [bytes([(k - 1) % 4 + 1]) for k in range(1, 51)]
    assert b"sent=50 late=0 missed=0 foreign=0" in out, out


def test_paced_sync_period_without_data(bus_name: str, processes: Any) -> None:
    with can.Bus(interface="hil", channel=bus_name, client_name="listener") as listener:
        proc = processes.hil("sync", "--can", f"hil:{bus_name}", "--period", "0.001", "--duration", "0.6",
                             stdout=-1, stderr=-1)
        frames = syncs_of(listener, 400)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert len(frames) == 400 and all(len(m.data) == 0 for m in frames)
    intervals = [float(b.timestamp) - float(a.timestamp) for a, b in itertools.pairwise(frames)]
    assert abs(statistics.median(intervals) - 0.001) < 50e-6  # its own timer, on the 1 ms grid
    stamps = [float(m.timestamp) for m in frames]
    phase = statistics.median((t % 0.001) for t in stamps)
    assert phase < 0.0005, phase  # aligned to k T of the bus clock (stamped just after k T)
    assert b"sent=" in out and b"late=" in out and b"missed=" in out


def test_paced_sync_skips_the_instants_it_slept_through(bus_name: str, processes: Any) -> None:
    """A paced producer stopped for 30 ms (SIGSTOP) sends no burst when it runs again: at most one SYNC in each
    period, the instants it slept through skipped and counted as missed (hil._native ticks_wall)."""
    period = 0.001
    with can.Bus(interface="hil", channel=bus_name, client_name="listener") as listener:
        proc = processes.hil("sync", "--can", f"hil:{bus_name}", "--period", str(period), "--duration", "0.6",
                             stdout=-1, stderr=-1)
        frames = syncs_of(listener, 100)
        os.kill(proc.pid, signal.SIGSTOP)
        time.sleep(0.03)
        os.kill(proc.pid, signal.SIGCONT)
        out, err = proc.communicate(timeout=30)
        while (msg := listener.recv(timeout=0.2)) is not None:
            if msg.arbitration_id == SYNC:
                frames.append(msg)
    assert proc.returncode == 0, err
    stamps = [float(m.timestamp) for m in frames]
    instants = [int(t // period) for t in stamps]  # a SYNC is stamped after its instant, before the next
    assert all(a < b for a, b in itertools.pairwise(instants)), "two SYNCs in one period: a burst after the stop"
    assert max(b - a for a, b in itertools.pairwise(instants)) >= 25, "no gap for the 30 ms it was stopped"
    figures = dict(field.split(b"=") for field in out.split() if field.count(b"=") == 1)
    missed, sent = int(figures[b"missed"]), int(figures[b"sent"])
    assert sent == len(frames)
    spanned = round((stamps[-1] - stamps[0]) / period) + 1
    assert missed >= 25 and abs(sent + missed - spanned) <= 2, (sent, missed, spanned)


def one_axis(tmp_path: Path, name: str) -> Path:
    head, *axes = SCARA.read_text().split("[[axis]]")
    path = tmp_path / f"{name}.toml"
    path.write_text("[[axis]]".join([head.replace('name = "scara"', f'name = "{name}"')
                                     .replace('can = "hil:scara"', f'can = "hil:{name}"'), axes[0]]))
    return path


def lockstep_run(tmp_path: Path, tag: str) -> bytes:
    name = f"det{os.getpid()}"  # the same name both times: the log carries it
    system = load_system(one_axis(tmp_path, name))
    log = tmp_path / f"{tag}.log"
    with Host.up(system, record=log) as host:
        assert host.launcher is not None
        assert [n.name for n in host.launcher.nodes if n.role is Role.SYNC] == ["sync"]
        assert not any("--sync-producer" in n.argv for n in host.launcher.nodes)
        host.servo_on()
        host.run(0.2)
        host.stop_recorder()
    return log.read_bytes()


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.slow
def test_lockstep_system_with_its_own_sync_node_is_bit_identical(tmp_path: Path) -> None:
    first, second = lockstep_run(tmp_path, "a"), lockstep_run(tmp_path, "b")
    syncs = [line for line in first.decode().splitlines() if " 080#" in line]
    assert len(syncs) > 200  # SYNC every ms from the sync node, through readiness, download and the run
    stamps = [round(float(line.split(")")[0].lstrip("(")) * 1e9) for line in syncs]
    assert all((t - QUANTUM_NS) % 1_000_000 == 0 for t in stamps)  # every one at k T + q
    assert first == second


def grid_run(name: str, use_grid: bool, monkeypatch: pytest.MonkeyPatch) -> tuple[list[tuple[int, bytes]], str]:
    """A SyncProducer in this process on a held lock-step bus, beside a timed client that sends SYNC itself at
    two instants (foreign SYNCs, which the producer takes between its own): (every frame a listener saw, with
    its bus time in ns, and the data), and the producer's figures."""
    import threading

    from hil.bus import timebase_for
    from hil.bus.client import HilBus
    from hil.loopstats import LoopStats
    from hil.sync_producer import SyncProducer

    if not use_grid:
        monkeypatch.setattr(HilBus, "send_on_grid", lambda self, *args, **kwargs: None)
    with can.Bus(interface="hil", channel=name, client_name="listener") as listener, \
            can.Bus(interface="hil", channel=name, timed=True, client_name="producer") as bus, \
            can.Bus(interface="hil", channel=name, timed=True, client_name="other") as other:
        loop = LoopStats("sync", 0.001, timebase_for(bus).now)
        producer = SyncProducer(bus, 0.001, counter=7, loop=loop)
        tb = timebase_for(other)

        def foreign() -> None:
            for at in (0.0505, 0.1305):
                while tb.recv_until(at) is not None:
                    pass
                other.send(can.Message(arbitration_id=SYNC, data=b"\x01", is_extended_id=False))
            while tb.recv_until(0.2) is not None:
                pass

        thread = threading.Thread(target=foreign)
        thread.start()
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            assert ctl.request("release")["ok"]
        stats = producer.run(until=0.2)
        thread.join(timeout=30)
        frames = [(round(float(m.timestamp) * 1e9), bytes(m.data)) for m in syncs_of(listener, 201, timeout=3.0)]
    return frames, f"{stats.summary()} samples={loop.samples} late={loop.late} missed={loop.missed}"


def test_sync_grid_sends_what_the_python_loop_sends(start_bus: Callable[..., str],
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """HilBus.send_on_grid (hil._native ticks) against the Python loop it replaces: the same SYNCs, counts
    and bus times, the foreign SYNCs taken between them, the same figures."""
    frames, figures = grid_run(start_bus("--mode", "lockstep", "--hold"), True, monkeypatch)
    python_frames, python_figures = grid_run(start_bus("--mode", "lockstep", "--hold"), False, monkeypatch)
    assert frames == python_frames
    assert figures == python_figures
    own = [(t, d) for t, d in frames if t % 1_000_000 == QUANTUM_NS]
    # the 200th is sent at 0.2 s and goes out with the producer's next wait, after run() returned
    assert own == [(k * 1_000_000 + QUANTUM_NS, bytes([(k - 1) % 7 + 1])) for k in range(1, 200)]
    assert [t for t, _ in frames if t % 1_000_000 != QUANTUM_NS] == [50_500_000 + QUANTUM_NS, 130_500_000 + QUANTUM_NS]
    assert "sent=200" in figures and "foreign=2" in figures and "samples=200 late=0 missed=0" in figures, figures
