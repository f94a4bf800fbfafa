"""The trajectory generator's requests on a real UNIQ global memory (hil/vme/mover.py), in process: a request
the record cannot mean is refused and the generator goes on, and a restarted generator resumes the move it
was playing bit for bit from the two records; the one-process cage (``hil vme --module all``) takes requests
through the same mover."""

from __future__ import annotations

import os
from collections.abc import Iterator

import can
import pytest

from hil.memory import DriveMode, GlobalMemory
from hil.memory import layout as L
from hil.memory.layout import MoveKind, MoveRefusal, MoveState
from hil.vme.cage import SERVO_PERIOD, Cage
from hil.vme.modules import ArmModel, ControllerConfig, Gains, VelocitySource
from hil.vme.mover import Mover
from hil.vme.request import Answer, MoveRequest, record_view
from hil.vme.trajectory import Limits, PathKind, PathSpec, Trajectory

P = 1e-3
LIM = (Limits(1.5, 5.0, 50.0),) * 3
STOPS = ((-2.9, 2.9), (-1.7, 1.7), (-2.7, 2.7))
START = (0.0, -1.5707963, 0.0)


@pytest.fixture
def mem() -> Iterator[GlobalMemory]:
    m = GlobalMemory.create(f"mover-{os.getpid()}", axes=3, card_layout="uniq")
    try:
        yield m
    finally:
        m.close()
        m.remove()


def hold() -> Trajectory:
    return Trajectory(PathSpec(PathKind.HOLD, START), LIM)


def answer(mem: GlobalMemory) -> Answer:
    return Answer.of(record_view(mem, L.VME_ANSWER_RECORD, L.VME_ANSWER).read())


def test_requests_the_record_cannot_mean_are_refused_and_the_generator_goes_on(mem: GlobalMemory) -> None:
    mover = Mover(mem, hold(), P)
    view = record_view(mem, L.VME_REQUEST_RECORD, L.VME_REQUEST)
    good = MoveRequest(MoveKind.JOINT, (3,), 1, LIM, STOPS, (0.0, 0.0, 0.2))
    bad = [good.words() | {"kind": 7},  # no such kind (the tool side writes any raw value)
           good.words() | {"axes": 0},  # no axis
           good.words() | {"jerk2": 0},  # a limit of 0
           good.words() | {"lower2": 1_000_000, "upper2": -1_000_000},  # stops the wrong way round
           MoveRequest(MoveKind.SINE, (3,), 1, LIM, STOPS, amplitude=(0.0, 0.0, 0.1)).words(),  # no frequency
           MoveRequest(MoveKind.SINE, (3,), 1, LIM, STOPS, amplitude=(0.0, 0.0, 1e-6), frequency=1e-6, duration=1.0,
                       lead_in=1).words()]  # a path of 2e6 s
    tool = GlobalMemory.open(mem.name, side="tool")
    try:
        tool_view = record_view(tool, L.VME_REQUEST_RECORD, L.VME_REQUEST)
        for k, words in enumerate(bad, start=1):
            tool_view.overwrite(**(words | {"request": k}))
            mover.poll(k, k * P)
            ans = answer(mem)
            assert ans.request == k and ans.state is MoveState.REFUSED and ans.reason is MoveRefusal.MALFORMED, (k, ans)
            assert mover.pose(k, k * P) == pytest.approx(START, abs=1e-6)  # held
    finally:
        tool.close()
    view.overwrite(**(good.words() | {"request": 100}))
    mover.poll(10, 10 * P)
    assert answer(mem).state is MoveState.PLAYING and mover.refused == len(bad)


def test_a_restarted_generator_resumes_the_move_bit_for_bit(mem: GlobalMemory) -> None:
    first = Mover(mem, hold(), P)
    view = record_view(mem, L.VME_REQUEST_RECORD, L.VME_REQUEST)
    view.overwrite(**MoveRequest(MoveKind.SINE, (2, 3), 1, LIM, STOPS, amplitude=(0.0, 0.1, 0.2), frequency=0.75,
                                 duration=1.0, lead_in=1).words())
    for n in range(5, 1000):
        first.poll(n, n * P)
    again = Mover(mem, hold(), P)  # the restarted module: the records alone
    assert again.playing is not None and again.origin == first.origin == 5
    for n in range(1000, 5200, 7):
        assert again.plan.at(again.time(n, n * P)) == first.plan.at(first.time(n, n * P))
    for n in range(1000, 5200):
        first.poll(n, n * P)
    assert answer(mem).state is MoveState.DONE
    done = Mover(mem, hold(), P)  # restarted after the end: holds the end pose (the sine's start)
    assert done.playing is None and done.pose(6000, 6.0) == pytest.approx(START, abs=1e-6)


def test_a_request_while_a_move_plays_is_refused_and_the_move_still_ends_done_with_its_own_answer(
        mem: GlobalMemory) -> None:
    mover = Mover(mem, hold(), P)
    view = record_view(mem, L.VME_REQUEST_RECORD, L.VME_REQUEST)
    move = MoveRequest(MoveKind.JOINT, (3,), 1, LIM, STOPS, (0.0, 0.0, 0.3))
    view.overwrite(**move.words())
    mover.poll(0, 0.0)
    view.overwrite(**(move.words() | {"request": 2, "target2": -300_000}))
    mover.poll(100, 0.1)
    ans = answer(mem)
    assert ans.state is MoveState.REFUSED and ans.reason is MoveRefusal.BUSY and ans.request == 2
    for n in range(101, 1000):
        mover.poll(n, n * P)
    ans = answer(mem)
    assert ans.state is MoveState.DONE and ans.request == 1, ans
    assert ans.start_pose == pytest.approx(START, abs=1e-6) and ans.end_pose[2] == pytest.approx(0.3, abs=1e-6)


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
