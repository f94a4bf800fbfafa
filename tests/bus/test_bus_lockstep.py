"""Lock-step time: deterministic logs, emulated timeouts, frame visibility."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest
from bus_support import BusFactory
from support import wait_clients, wait_for

from hil import futex
from hil.bus.client import control
from hil.bus.timing import frame_length

NODE = str(Path(__file__).with_name("lockstep_node.py"))


def scripted_run(start_bus: BusFactory, tmp_path: Path, tag: str, periods: int = 40) -> bytes:
    name = start_bus("--mode", "lockstep", "--hold", name="det")
    log = tmp_path / f"{tag}.log"
    expected = periods + 2 * periods + 1
    procs = [subprocess.Popen([sys.executable, "-m", "hil.cli.main", "bus", "record", name, str(log),
                               "--count", str(expected)], stdout=subprocess.DEVNULL)]
    wait_clients(name, 1)
    procs += [subprocess.Popen([sys.executable, NODE, name, role, node, str(periods)])
              for role, node in (("echo", "echo2"), ("master", "master"), ("echo", "echo1"))]
    try:
        wait_clients(name, 4)
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            assert ctl.request("release")["ok"]
        for proc in procs:
            try:
                assert proc.wait(timeout=30) == 0
            except subprocess.TimeoutExpired:
                with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
                    pytest.fail(f"{proc.args} did not finish; bus: {ctl.request('info')}")
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            ctl.request("shutdown")
        time.sleep(0.3)
    return log.read_bytes()


def test_same_script_gives_the_same_log_bit_for_bit(start_bus: BusFactory, tmp_path: Path) -> None:
    first = scripted_run(start_bus, tmp_path, "first")
    second = scripted_run(start_bus, tmp_path, "second")
    lines = first.decode().splitlines()
    assert len(lines) == 40 * 3 + 1
    # SYNC k is sent at k ms (the grid) and stamped on delivery one quantum (10 us) later; the
    # answers follow one quantum after that, lower ID first.
    assert lines[0].startswith("(0.001010)") and "080#0000" in lines[0]
    assert lines[1].startswith("(0.001020)") and "181#0000" in lines[1]
    assert lines[2].startswith("(0.001020)") and "182#0000" in lines[2]
    assert first == second


def test_emulated_timeout_runs_faster_than_wall_clock(start_bus: BusFactory) -> None:
    name = start_bus("--mode", "lockstep")
    with can.Bus(interface="hil", channel=name, timed=True) as bus:
        t0 = time.monotonic()
        assert bus.now() == 0.0  # type: ignore[attr-defined]
        assert bus.recv(timeout=5.0) is None  # five emulated seconds
        assert bus.now() == pytest.approx(5.0)  # type: ignore[attr-defined]
        assert time.monotonic() - t0 < 2.0


@pytest.mark.skipif(futex.native is None, reason="the compiled accelerator is not built here")
def test_a_lone_timed_client_moves_the_clock_without_a_wake_call(start_bus: BusFactory) -> None:
    """Its own wait makes it due at its next instant: nobody sleeps on its clock bit, so no futex wake."""
    name = start_bus("--mode", "lockstep")
    assert futex.native is not None
    with can.Bus(interface="hil", channel=name, timed=True) as bus:
        before = futex.native.stats()["wake_calls"]
        for k in range(1, 21):
            assert bus.recv(timeout=0.001) is None
            assert bus.now() == pytest.approx(k * 0.001)  # type: ignore[attr-defined]
        assert futex.native.stats()["wake_calls"] == before


def in_thread(target: Callable[[], None]) -> threading.Thread:
    """Each timed client waits in its own thread, as it would in its own process."""
    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread


def test_frame_sent_at_t_is_visible_one_quantum_later(start_bus: BusFactory) -> None:
    name = start_bus("--mode", "lockstep", "--quantum", "0.000050", "--hold")
    with can.Bus(interface="hil", channel=name, timed=True, client_name="a") as a, \
            can.Bus(interface="hil", channel=name, timed=True, client_name="b") as b:
        assert b.recv(timeout=0) is None  # nothing at this instant; no time passes

        def sender() -> None:
            try:
                a.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01"))
                assert a.recv(timeout=0.001) is None  # a waits 1 ms
            finally:
                a.shutdown()  # a timed client that neither waits nor leaves would hold the clock

        thread = in_thread(sender)
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            ctl.request("release")
        msg = b.recv(timeout=0.01)  # b is woken by the frame
        assert msg is not None and msg.timestamp == pytest.approx(50e-6)
        assert b.now() == pytest.approx(50e-6)  # type: ignore[attr-defined]
        assert b.recv(timeout=0.01) is None
        thread.join(timeout=10)
        assert a.now() == pytest.approx(0.001)  # type: ignore[attr-defined]
        assert b.now() == pytest.approx(0.01005)  # type: ignore[attr-defined]


def test_bit_timing_and_arbitration(start_bus: BusFactory) -> None:
    name = start_bus("--mode", "lockstep", "--bitrate", "1000000", "--hold")
    with can.Bus(interface="hil", channel=name, timed=True, client_name="hi") as high, \
            can.Bus(interface="hil", channel=name, timed=True, client_name="lo") as low, \
            can.Bus(interface="hil", channel=name, timed=True, client_name="rx") as rx:
        zeros = bytes(8)

        def sender(node: can.BusABC, ident: int) -> Callable[[], None]:
            def run() -> None:
                try:
                    node.send(can.Message(arbitration_id=ident, is_extended_id=False, data=zeros))
                    deadline = node.now() + 0.01  # type: ignore[attr-defined]
                    while node.recv_until(deadline) is not None:  # type: ignore[attr-defined]
                        pass  # the other sender's frame
                finally:
                    node.shutdown()
            return run

        threads = [in_thread(sender(low, 0x200)), in_thread(sender(high, 0x100))]
        with control(name) as ctl:
            wait_for(lambda: {c["name"] for c in ctl.request("info")["clients"] if c["submitted"]} == {"hi", "lo"},
                     20, "the senders' frames reaching the bus")
            ctl.request("release")  # both frames are pending when the clock starts
        first, second = rx.recv(timeout=0.01), rx.recv(timeout=0.01)
        assert first is not None and second is not None
        assert (first.arbitration_id, second.arbitration_id) == (0x100, 0x200), "lowest ID wins arbitration"
        bits_1 = frame_length(first).total
        bits_2 = frame_length(second).total
        assert first.timestamp == pytest.approx(bits_1 * 1e-6)
        assert second.timestamp == pytest.approx((bits_1 + bits_2) * 1e-6)
        load = rx.request("info")["load"]  # type: ignore[attr-defined]
        assert 0 < load <= 1
        assert rx.recv(timeout=0.02) is None
        for thread in threads:
            thread.join(timeout=10)


@pytest.mark.skipif(futex.native is None, reason="the compiled accelerator is not built here")
def test_a_grid_that_takes_no_frames_sleeps_in_one_call_and_keeps_the_same_instants(start_bus: BusFactory) -> None:
    """Periodic on a hil client without on_frame waits with HilBus.sleep_until: the same instants as
    recv_until's wait (a second client on the plain path beside it), its frames of each instant sent with
    that wait; with a frame waiting, sleep_until declines and recv_until takes it."""
    from hil.bus.timebase import Periodic

    name = start_bus("--mode", "lockstep", "--hold")
    seen: dict[str, list[tuple[float, float]]] = {"fast": [], "plain": []}
    with can.Bus(interface="hil", channel=name, timed=True, client_name="fast",
                 can_filters=[{"can_id": 0x7FF, "can_mask": 0x7FF}]) as fast, \
            can.Bus(interface="hil", channel=name, timed=True, client_name="plain") as plain:

        def grid() -> None:
            try:
                periodic = Periodic(fast, 0.001, start=0.0)  # type: ignore[arg-type]
                assert periodic._sleep is not None
                for k in range(1, 11):
                    periodic.wait()
                    seen["fast"].append((periodic.deadline(k), fast.now()))  # type: ignore[attr-defined]
                    fast.send(can.Message(arbitration_id=0x100 + k, is_extended_id=False, data=b"\x01"))
            finally:
                fast.shutdown()

        thread = in_thread(grid)
        with can.Bus(interface="hil", channel=name, control_only=True) as ctl:
            ctl.request("release")
        got = []
        for k in range(1, 11):
            deadline = k * 1_000_000 / 1e9  # the grid in whole nanoseconds, as Periodic computes it
            while (msg := plain.recv_until(deadline)) is not None:  # type: ignore[attr-defined]
                got.append((msg.arbitration_id, round(msg.timestamp * 1e6)))
            seen["plain"].append((deadline, plain.now()))  # type: ignore[attr-defined]
        thread.join(timeout=10)
        assert seen["fast"] == seen["plain"] and len(seen["fast"]) == 10, seen
        # each instant's frame went out with the next wait, stamped at its instant plus the quantum
        assert got[:9] == [(0x100 + k, k * 1000 + 10) for k in range(1, 10)]
    with can.Bus(interface="hil", channel=name, timed=True, client_name="c") as c, \
            can.Bus(interface="hil", channel=name, client_name="d") as d:
        d.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=b"\x02"))
        wait_for(lambda: c.sleep_until(c.now() + 0.001) is False, 10, "sleep_until declining")  # type: ignore[attr-defined]
        msg = c.recv(timeout=0.001)  # (due one quantum after it was sent)
        assert msg is not None and msg.arbitration_id == 0x55
        start = c.now()  # type: ignore[attr-defined]
        assert c.sleep_until(start + 0.002) is True  # type: ignore[attr-defined]
        assert c.now() == pytest.approx(start + 0.002)  # type: ignore[attr-defined]
        assert c.sleep_until(c.now()) is False  # type: ignore[attr-defined]


@pytest.mark.parametrize("transport", ["ring", "relay"])
def test_a_compiled_node_loop_runs_on_a_timed_ring_client_only(start_bus: BusFactory, transport: str) -> None:
    """HilBus.loop_port and segment_id, what the compiled node loops are built on: a timed lock-step client
    of the ring transport has both; an untimed client has no loop port; the relay transport neither (the
    nodes there take their Python paths, and must start)."""
    name = start_bus("--mode", "lockstep", "--hold", "--transport", transport)
    with can.Bus(interface="hil", channel=name, timed=True, extra_segments="mech") as timed, \
            can.Bus(interface="hil", channel=name) as untimed:
        assert untimed.loop_port() is None  # type: ignore[attr-defined]
        ids = (timed.segment_id(None), timed.segment_id("mech"))  # type: ignore[attr-defined]
        if transport == "relay":
            assert timed.loop_port() is None and ids == (None, None)  # type: ignore[attr-defined]
        else:
            assert (timed.loop_port() is not None) == (futex.native is not None)  # type: ignore[attr-defined]
            assert None not in ids and ids[0] != ids[1]
            assert timed.segment_id("amp") is None  # type: ignore[attr-defined]


@pytest.mark.skipif(futex.native is None, reason="hil/_native.c not built")
def test_frames_a_loop_hands_back_on_a_paced_bus_go_out_at_once(start_bus: BusFactory) -> None:
    """A compiled loop handing a paced client back with frames it could not write (the fast path refused
    them): they are written then, as the client's own sends are; no wait of its comes to take them."""
    from hil.bus import wire

    name = start_bus("--mode", "paced")
    with can.Bus(interface="hil", channel=name) as node, can.Bus(interface="hil", channel=name) as listener:
        port = node.loop_port()  # type: ignore[attr-defined]
        assert port is not None
        msg = can.Message(arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False)
        gseg = node.segment_id(None)  # type: ignore[attr-defined]
        got = port.handover([(gseg, msg.arbitration_id, False)])
        assert got is not None
        (targets,), generation, outbox = got
        assert outbox == []
        port.take_back([(targets, gseg, msg.arbitration_id, wire.frame_flags(msg), 2, b"\x01\x02")], generation)
        seen = listener.recv(timeout=5.0)
        assert seen is not None and seen.arbitration_id == 0x181 and bytes(seen.data) == b"\x01\x02"


@pytest.mark.skipif(futex.native is None, reason="hil/_native.c not built")
def test_a_paced_client_behind_its_sender_hands_what_it_pulled_to_its_loop(start_bus: BusFactory) -> None:
    """RingPort.take_due: the frames a paced client's Python path pulled and has not taken go to its loop, in
    the order they came, so that it can hand the client to the loop again (handover refuses while any are
    held); in lock-step time nothing (the order there is the Python sort's)."""
    paced = start_bus("--mode", "paced")
    with can.Bus(interface="hil", channel=paced) as node, can.Bus(interface="hil", channel=paced) as sender:
        for k in range(4):
            sender.send(can.Message(arbitration_id=0x301, data=bytes([k]), is_extended_id=False))
        first = node.recv(timeout=5.0)  # the Python path pulls all four, takes one
        assert first is not None and bytes(first.data) == b"\x00"
        port = node.loop_port()  # type: ignore[attr-defined]
        assert port.handover([]) is None  # three held: the loop cannot take over
        assert port.take_due(2) == []  # more than the loop holds: they stay
        due = port.take_due(32)
        assert [rec[-1] for rec in due] == [b"\x01", b"\x02", b"\x03"] and not port.ready
        assert port.handover([]) is not None
        port.take_back([], 0, due[1:])  # the loop took one: the rest go back, in order
        assert [bytes(m.data) for m in (node.recv(timeout=5.0), node.recv(timeout=5.0))] == [b"\x02", b"\x03"]
    lockstep = start_bus("--mode", "lockstep")
    with can.Bus(interface="hil", channel=lockstep, timed=True) as node:
        port = node.loop_port()  # type: ignore[attr-defined]
        port.ready.append((0, 0, 0x301, 0, 1, 0, 0, 1, b"\x00"))
        assert port.take_due(32) == [] and len(port.ready) == 1
        port.ready.clear()
