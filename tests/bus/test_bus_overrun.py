"""A reader that falls behind: overrun within its stall time, at a packet boundary on the relay."""

from __future__ import annotations

import subprocess
import sys
import time

import can
import pytest
from bus_support import COUNTING_SENDER, BusFactory

from hil.bus.client import BusGoneError


@pytest.mark.parametrize("transport", ["relay", "ring"])
@pytest.mark.slow
def test_steady_slow_reader_is_overrun_with_whole_frames_then_the_reason(start_bus: BusFactory, transport: str) -> None:
    """A reader taking ~8,000 frames/s never lets its queue drain: it is declared overrun (before, it
    paced every sender down to its own rate and never was), and what it reads up to the ERROR is
    whole frames in order (before, the ERROR could land inside a partly sent frame)."""
    name = start_bus("--transport", transport, "--stall-timeout", "0.5")
    with can.Bus(interface="hil", channel=name) as slow:
        sender = subprocess.Popen([sys.executable, "-c", COUNTING_SENDER, name])
        try:
            expected = None
            frames = 0
            with pytest.raises(BusGoneError, match="overrun"):
                for _ in range(400_000):  # ~50 s at this pace: far beyond the stall time
                    msg = slow.recv(timeout=60 if expected is None else 10)  # the sender's start may be slow
                    assert msg is not None, "the sender stopped: the bus held it back for good"
                    assert msg.arbitration_id == 0x500 and msg.dlc == 8 and len(msg.data) == 8
                    counter = int.from_bytes(msg.data, "little")
                    assert expected is None or counter == expected, "a frame was lost or corrupted"
                    expected = counter + 1
                    frames += 1
                    if frames % 8 == 0:
                        time.sleep(0.001)  # a steady ~8,000 frames/s, well below the sender's rate
            assert frames > 0
        finally:
            sender.kill()
            sender.wait(timeout=10)


@pytest.mark.parametrize("transport", ["relay", "ring"])
def test_send_with_a_timeout_raises_when_held_back_and_the_bus_stays(start_bus: BusFactory, transport: str) -> None:
    """python-can's send(timeout): wait at most that long, then CanOperationError; the sender is not
    disconnected and sends again once the reader that held it back is gone."""
    name = start_bus("--transport", transport, "--stall-timeout", "60")
    with can.Bus(interface="hil", channel=name) as sender:
        slow = can.Bus(interface="hil", channel=name)  # never reads
        msg = can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes(8))
        try:
            with pytest.raises(can.CanOperationError) as refused:
                for _ in range(2_000_000):  # far more than the bus queues for one reader
                    sender.send(msg, timeout=0.05)
            assert not isinstance(refused.value, BusGoneError)
        finally:
            slow.shutdown()
        for _ in range(100):  # the full reader left: nothing holds the sender back any more
            try:
                sender.send(msg, timeout=1.0)
                break
            except can.CanOperationError as exc:
                assert not isinstance(exc, BusGoneError)
                time.sleep(0.05)
        else:
            pytest.fail("the sender stayed held back after the slow reader left")


REAL_TIME_SENDER = r"""
import os, sys
import can
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
except PermissionError:
    print("no-permission"); sys.exit(0)
with can.Bus(interface="hil", channel=sys.argv[1]) as bus:
    msg = can.Message(arbitration_id=0x501, data=bytes(8), is_extended_id=False)
    refused = 0
    for _ in range(int(sys.argv[2])):
        try:
            bus.send(msg, timeout=0)  # back-pressure would refuse at once: the reader's ring is full
        except can.CanOperationError:
            refused += 1
    print(f"refused={refused}")
"""


def test_a_real_time_sender_overruns_a_full_reader_at_once_on_a_paced_bus(start_bus: BusFactory) -> None:
    """A SCHED_FIFO sender never waits for a reader (a real-time node must keep its deadline): the
    reader whose ring is full is overrun at the first frame that finds no room, not after the stall time."""
    from hil.bus.shm import RING_RECORDS

    name = start_bus("--stall-timeout", "600")  # the stall time never runs out in this test
    with can.Bus(interface="hil", channel=name) as idle:  # never reads
        out = subprocess.run([sys.executable, "-c", REAL_TIME_SENDER, name, str(RING_RECORDS + 100)],
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        if "no-permission" in out.stdout:
            pytest.skip("SCHED_FIFO is not permitted here (no CAP_SYS_NICE, RLIMIT_RTPRIO 0)")
        assert "refused=0" in out.stdout, out.stdout  # no frame refused: nobody waited for the idle reader
        frames = 0
        with pytest.raises(BusGoneError, match="overrun"):
            while idle.recv(timeout=5) is not None:
                frames += 1
        assert frames == RING_RECORDS  # every frame its ring held, then the reason
