"""The card's sample path stays lean: Python calls per sample, counted (load-independent) on a real card loop.

The card runs in-process on a python-can virtual bus beside a real global memory; a second client of the
bus plays the drive: before each sample it sends SYNC and TPDO1 (and, at the start, the statusword and the
absolute position), so the card never waits and every call counted is the card's own work or python-can's
receive and send. docs/card.md "Cost per sample" has the figures; ``-s`` prints them.
"""

from __future__ import annotations

import re
import sys
import time
from collections.abc import Iterator
from types import FrameType
from typing import Any

import can
import pytest
from card_helpers import unique

from hil.canopen.protocol import FunctionCode
from hil.joint_card.card import JointCard
from hil.joint_card.image import build_image
from hil.memory import ControlMode, GlobalMemory, ServoRequest, remove
from hil.servo_drive import objects as od

PDOS = od.DRIVE_PDOS
FEEDBACK, STATUS, ABSOLUTE = PDOS.tpdo(od.ENCODER_COUNTER), PDOS.tpdo(od.STATUSWORD), PDOS.tpdo(od.POSITION_ACTUAL)
OPERATION_ENABLED = 0x0237
#: calls per sample into hil's and the firmware models' code, and of builtins from it (python-can's own are
#: not counted). Before the sample path was cut (December) a sample made 119 (1 axis) and 149 (4 axes);
#: then 86 and 103; with the commands and exchange entries read as one record group, 76 and 76 (the
#: neighbours no longer add calls).
MAX_CALLS = {1: 84, 4: 84}
OWN = re.compile(r"[/\\](hil|firmware_models)[/\\]")
SAMPLES = 300


class Rig:
    """A memory of ``axes`` cards, card 1 running PID servo-on, and the bus client that plays its drive."""

    def __init__(self, axes: int) -> None:
        self.name = unique("cost")
        self.host = GlobalMemory.create(self.name, axes=axes, sample_period=1e-3)
        self.mem = GlobalMemory.open(self.name, side="card", card=0)
        self.card_bus = can.Bus(interface="virtual", channel=self.name)
        self.drive_bus = can.Bus(interface="virtual", channel=self.name)
        self.card = JointCard(self.card_bus, self.mem, 1, download_thread=False)
        self.counter = 0

    def close(self) -> None:
        for bus in (self.card_bus, self.drive_bus):
            bus.shutdown()
        self.mem.close()
        self.host.close()
        remove(self.name)

    def feed(self, first: bool = False) -> None:
        """This sample's frames, as the drive sends them after SYNC."""
        self.drive_bus.send(can.Message(arbitration_id=int(FunctionCode.SYNC), is_extended_id=False, data=b""))
        if first:
            self.drive_bus.send(STATUS.message(1, OPERATION_ENABLED, 0))
            self.drive_bus.send(ABSOLUTE.message(1, 500, 0))
        self.counter = (self.counter + 37) % 65536
        self.drive_bus.send(FEEDBACK.message(1, self.counter, 1234))

    def sample(self) -> None:
        self.feed()
        assert self.card.sample()
        if self.card.sample_counter % 64 == 0:  # the host drains the log ring
            self.host.card(0).log.drain()


@pytest.fixture(params=[1, 4])
def rig(request: pytest.FixtureRequest) -> Iterator[Rig]:
    r = Rig(request.param)
    try:
        r.card.start()
        r.host.card(0).command.write(servo_request=int(ServoRequest.ON), control_mode=int(ControlMode.POSITION),
                                     setpoint_position=2000)
        assert r.card.offer_image(build_image("pid", {"kp": 40.0, "kd": 1.5, "ki": 2.0})) == 0
        r.feed(first=True)
        for _ in range(20):
            r.card.sample()
            r.feed()
        r.card.sample()
        assert r.card.servo_active and r.card.model_running and r.card.stats.feedback_missing < 3
        yield r
    finally:
        r.card.shutdown()
        r.close()


def _calls_per_sample(rig: Rig, samples: int) -> float:
    calls = 0

    def count(frame: FrameType, event: str, arg: Any) -> None:
        nonlocal calls  # a call into hil's code, or a builtin called from it (python-can's are not counted)
        if event in ("call", "c_call") and OWN.search(frame.f_code.co_filename):
            calls += 1

    total = 0
    for _ in range(samples):
        rig.feed()
        sys.setprofile(count)
        try:
            rig.card.sample()
        finally:
            sys.setprofile(None)
        total += 1
        if rig.card.sample_counter % 64 == 0:
            rig.host.card(0).log.drain()
    return calls / total


def test_a_sample_makes_few_calls(rig: Rig) -> None:
    axes = rig.host.axes
    per_sample = _calls_per_sample(rig, SAMPLES)
    missing = rig.card.stats.feedback_missing
    start = time.process_time()
    for _ in range(SAMPLES):
        rig.sample()
    cpu = (time.process_time() - start) / SAMPLES
    print(f"\n{axes} axes: {per_sample:.0f} calls per sample, {cpu * 1e6:.0f} us CPU per sample (feed included)")
    assert rig.card.stats.feedback_missing == missing  # every sample had its feedback: the path measured
    assert per_sample <= MAX_CALLS[axes], f"{per_sample:.0f} calls per sample, at most {MAX_CALLS[axes]}"
