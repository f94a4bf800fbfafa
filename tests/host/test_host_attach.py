"""External python-can clients on a running lock-step system see every frame, in the one order.

A recorder (plain ``recv`` loop, as ``hil bus record`` and can.logger do), a can.viewer-style
client (a ``can.Notifier`` thread feeding a ``BufferedReader``) and the ``canopen`` library
(``Network.connect(interface="hil")``, its own notifier) attach to a 2-axis SCARA in lock-step
time while the host holds the clock, so all three start at the same instant. After 200 samples
their frame lists must be identical, hold every axis's per-sample command and feedback exactly
once per SYNC period, and give the frames of each instant in arbitration order.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import threading

import can
import canopen
import pytest

from hil.canopen.node import FunctionCode
from hil.canopen.pdo import RPDO_BASES, TPDO_BASES
from hil.host.session import Host
from hil.host.system import TimeMode, load_system

MARKER = 0x7EE  # an identifier no node uses
SAMPLES = 200
SYNC = int(FunctionCode.SYNC)
Frame = tuple[float, int, bytes]


class Collect(can.Listener):
    def __init__(self) -> None:
        self.frames: list[Frame] = []
        self.marker = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.timestamp, msg.arbitration_id, bytes(msg.data)))
        if msg.arbitration_id == MARKER:
            self.marker.set()


def brief(frames: list[Frame]) -> list[tuple[float, str]]:
    return [(round(t, 6), hex(cob)) for t, cob, _ in frames]


@pytest.mark.slow
def test_recorder_viewer_and_canopen_see_every_frame_in_the_global_order() -> None:
    base = load_system("scara", name=f"attach{os.getpid()}")
    system = dataclasses.replace(base, axes=base.axes[:2], time_mode=TimeMode.LOCKSTEP)
    nodes = [a.drive_node for a in system.axes]
    with Host.up(system) as host:
        host.servo_on()
        host.run(0.02)
        # the host is a timed client at its instant: the clock stands still while the three attach
        recorder = can.Bus(interface="hil", channel=system.bus.name, client_name="recorder")
        viewer_bus = can.Bus(interface="hil", channel=system.bus.name, client_name="viewer")
        viewer = Collect()
        notifier = can.Notifier(viewer_bus, [viewer], timeout=0.05)
        network = canopen.Network()
        network.connect(interface="hil", channel=system.bus.name)
        by_canopen = Collect()
        assert network.notifier is not None
        network.notifier.add_listener(by_canopen)
        try:
            host.run(SAMPLES * system.sample_period)
            with can.Bus(interface="hil", channel=system.bus.name, client_name="marker") as marker:
                marker.send(can.Message(arbitration_id=MARKER, is_extended_id=False, data=b"end"))
            host.run(2 * system.sample_period)  # the marker is delivered once the clock moves on
            recorded = Collect()
            while not recorded.marker.is_set():
                msg = recorder.recv(timeout=30)
                assert msg is not None, "the recorder did not get the marker"
                recorded.on_message_received(msg)
            assert viewer.marker.wait(30) and by_canopen.marker.wait(30)
        finally:
            notifier.stop()
            viewer_bus.shutdown()
            recorder.shutdown()
            network.disconnect()

    def upto_marker(frames: list[Frame]) -> list[Frame]:
        return frames[: [f[1] for f in frames].index(MARKER) + 1]

    seen = upto_marker(recorded.frames)
    for who, frames in (("viewer", viewer.frames), ("canopen", by_canopen.frames)):
        other = upto_marker(frames)
        if other != seen:
            i = next((k for k, (x, y) in enumerate(zip(seen, other, strict=False)) if x != y), len(other))
            raise AssertionError(f"the {who} differs from the recorder at frame {i}: {brief(other[i - 3: i + 6])} "
                                 f"instead of {brief(seen[i - 3: i + 6])}")
    syncs = [i for i, f in enumerate(seen) if f[1] == SYNC]
    assert len(syncs) >= SAMPLES
    per_sample = {RPDO_BASES[0] + n for n in nodes} | {TPDO_BASES[0] + n for n in nodes}
    for a, b in itertools.pairwise(syncs):
        ids = [f[1] for f in seen[a + 1: b]]
        for cob in per_sample:
            assert ids.count(cob) == 1, f"COB-ID 0x{cob:X} {ids.count(cob)} times in {brief(seen[a: b + 1])}"
    assert [f[0] for f in seen] == sorted(f[0] for f in seen)  # bus time never goes back
    for _, instant in itertools.groupby(seen, key=lambda f: f[0]):
        ids = [f[1] for f in instant]
        assert ids == sorted(ids), "frames of one instant out of arbitration order"
