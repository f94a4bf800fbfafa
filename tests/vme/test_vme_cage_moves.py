"""The one-process cage (``hil vme --module all``) takes the host's move requests as the split cage's
trajectory module does (hil/vme/mover.py): driven period by period in process on a real UNIQ global
memory, with the tool side writing the request record as ``hil host move`` does."""

from __future__ import annotations

import os
from collections.abc import Iterator

import can
import pytest

from hil.memory import DriveMode, GlobalMemory
from hil.memory import layout as L
from hil.memory.layout import MoveKind, MoveState
from hil.vme.cage import SERVO_PERIOD, Cage
from hil.vme.modules import ArmModel, ControllerConfig, Gains, VelocitySource
from hil.vme.request import Answer, MoveRequest, record_view
from hil.vme.trajectory import Limits, PathKind, PathSpec, Trajectory

LIM = (Limits(1.5, 5.0, 50.0),) * 3
STOPS = ((-2.9, 2.9), (-1.7, 1.7), (-2.7, 2.7))
START = (0.0, -1.5707963, 0.0)


@pytest.fixture
def mem() -> Iterator[GlobalMemory]:
    m = GlobalMemory.create(f"cage-moves-{os.getpid()}", axes=3, card_layout="uniq")
    try:
        yield m
    finally:
        m.close()
        m.remove()


def cage(mem: GlobalMemory, bus: can.BusABC) -> Cage:
    cfg = ControllerConfig(DriveMode.CURRENT, [Gains(2000.0, 0.0)] * 3, [Gains(2000.0, 0.0)] * 3, 0.1, True,
                           VelocitySource.OBSERVER)
    return Cage(bus, mem, (1, 2, 3), cfg, Trajectory(PathSpec(PathKind.HOLD, START), list(LIM)),
                ArmModel(15.0, START))


def test_the_one_process_cage_plays_a_requested_move(mem: GlobalMemory) -> None:
    with can.Bus(interface="virtual", channel=f"cage-moves-{os.getpid()}") as bus:
        c = cage(mem, bus)
        for k in range(5):
            c.tick(k * SERVO_PERIOD)
        assert c.storage.qd == pytest.approx(list(START), abs=1e-9)  # the command line's path: a hold
        tool = GlobalMemory.open(mem.name, side="tool")
        try:
            record_view(tool, L.VME_REQUEST_RECORD, L.VME_REQUEST).overwrite(
                **MoveRequest(MoveKind.JOINT, (3,), 1, LIM, STOPS, (0.0, -1.5707963, 0.2)).words())
        finally:
            tool.close()
        answers = record_view(mem, L.VME_ANSWER_RECORD, L.VME_ANSWER)
        k = 5
        c.tick(k * SERVO_PERIOD)
        assert Answer.of(answers.read()).state is MoveState.PLAYING
        while Answer.of(answers.read()).state is MoveState.PLAYING and k < 5000:
            k += 1
            c.tick(k * SERVO_PERIOD)
        ans = Answer.of(answers.read())
        assert ans.state is MoveState.DONE and ans.request == 1 and k < 5000
        assert c.storage.qd == pytest.approx([0.0, -1.5707963, 0.2], abs=1e-6)  # the move's end, then held
