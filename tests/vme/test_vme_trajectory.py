"""The VME cage's trajectory generator (seed 002 §4.1, §4.3): limits honoured, the pretest refuses what
the arm cannot do, the Cartesian line is straight at the wrist."""

from __future__ import annotations

import dataclasses
import math

import pytest

from hil.errors import ConfigError
from hil.memory.layout import MoveRefusal
from hil.vme.trajectory import Limits, PathKind, PathSpec, PretestError, Trajectory, forward, inverse

LIM = [Limits(1.5, 5.0, 50.0)] * 3
P = 1e-3


def test_a_joint_line_keeps_its_limits_and_ends_at_rest_on_the_goal() -> None:
    t = Trajectory(PathSpec(PathKind.JOINT_LINE, (0.0, 0.0, -0.6), (0.0, 0.0, 0.6)), LIM)
    t.pretest(P)
    peak = max(abs(t.at(k * P)[1][2]) for k in range(round(t.end / P)))
    assert peak <= 1.5 + 1e-9 and peak > 0.7
    q, w, a = t.at(t.end + 0.1)
    assert q[2] == pytest.approx(0.6) and w == [0.0] * 3 and a == [0.0] * 3


def test_the_pretest_refuses_a_move_through_the_stops_and_a_sine_that_starts_moving() -> None:
    with pytest.raises(ConfigError, match="stops"):
        Trajectory(PathSpec(PathKind.JOINT_LINE, (0.0, 0.0, 0.0), (0.0, 2.0, 0.0)), LIM).pretest(P)
    with pytest.raises(ConfigError, match="velocity jumps"):
        Trajectory(PathSpec(PathKind.JOINT_SINE, (0.0, 0.0, 0.0), amplitude=(0.0, 0.0, 0.4), duration=2.0),
                   LIM).pretest(P)


def test_a_cartesian_line_is_straight_at_the_wrist() -> None:
    start = (0.0, 0.3, 0.6)
    goal = (0.6, 0.2, 0.3)
    t = Trajectory(PathSpec(PathKind.CARTESIAN_LINE, start, goal), LIM)
    t.pretest(P)
    p0, p1 = forward(start), goal
    for k in range(0, round(t.end / P), 50):
        p = forward(t.at(k * P)[0])
        # distance from the line p0-p1
        d = [b - a for a, b in zip(p0, p1, strict=True)]
        r = [b - a for a, b in zip(p0, p, strict=True)]
        u = sum(x * y for x, y in zip(d, r, strict=True)) / sum(x * x for x in d)
        off = math.dist(p, [a + u * x for a, x in zip(p0, d, strict=True)])
        assert off < 1e-9 and -1e-9 <= u <= 1 + 1e-9
    assert forward(inverse(*goal)) == pytest.approx(goal)


def test_a_sine_with_a_lead_in_passes_the_pretest_starts_and_ends_at_rest_and_reaches_its_amplitude() -> None:
    spec = PathSpec(PathKind.JOINT_SINE, (0.0, 0.0, 0.0), amplitude=(0.0, 0.0, 0.2), frequency=0.75, duration=1.3,
                    lead_in=1)
    t = Trajectory(spec, LIM)
    t.pretest(P)  # the same sine without the lead-in is refused (above)
    assert t.end == pytest.approx(3 / 0.75)  # a period in, the 1.3 s rounded up to one period, a period out
    q0, w0, a0 = t.at(P)
    assert abs(q0[2]) < 1e-9 and abs(w0[2]) < 1e-6 and abs(a0[2]) < 1e-3  # leaves rest smoothly
    q, w, a = t.at(t.end)
    assert q == [0.0] * 3 and w == [0.0] * 3 and a == [0.0] * 3
    peak = max(abs(t.at(k * P)[0][2]) for k in range(round(t.end / P)))
    assert peak == pytest.approx(0.2, abs=1e-4)
    with pytest.raises(PretestError, match="jerk") as refused:  # 0.5 rad at 1 Hz: 124 rad/s^3 at full amplitude
        Trajectory(dataclasses.replace(spec, amplitude=(0.0, 0.0, 0.5), frequency=1.0), LIM).pretest(P)
    assert refused.value.reason is MoveRefusal.JERK and refused.value.joint == 3
