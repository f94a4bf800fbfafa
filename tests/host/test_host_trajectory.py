"""The trajectory generator: limits respected by construction, pre-tested, impermissible moves refused."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.host.trajectory import (
    JointLimits,
    Pose,
    ScaraKinematics,
    SCurve,
    Trajectory,
    TrajectoryError,
    cartesian_move,
    joint_move,
    step,
)

T = 0.001
LIMITS = {1: JointLimits(-2.0, 2.0, 3.0, 15.0, 200.0), 2: JointLimits(-2.4, 2.4, 4.0, 20.0, 300.0),
          3: JointLimits(0.0, 0.175, 0.5, 2.0, 20.0), 4: JointLimits(-6.0, 6.0, 6.0, 30.0, 500.0)}


def test_scurve_reaches_its_limits_and_the_distance() -> None:
    c = SCurve.plan(2.0, 1.0, 2.0, 10.0)  # long: cruise at 1 rad/s
    t = np.arange(0, c.duration + T, T)
    p, v, a = c.sample(t)
    assert p[-1] == 2.0 and abs(v.max() - 1.0) < 1e-9 and abs(a.max() - 2.0) < 1e-9
    assert np.all(np.diff(p) >= -1e-15)
    short = SCurve.plan(0.01, 1.0, 2.0, 10.0)  # too short for either limit: jerk bound only
    _, v2, a2 = short.sample(np.arange(0, short.duration, T / 10))
    assert v2.max() < 1.0 and a2.max() < 2.0 + 1e-9


@settings(max_examples=60, deadline=None)
@given(st.floats(-2.0, 2.0), st.floats(-2.0, 2.0), st.floats(-2.4, 2.4), st.floats(-2.4, 2.4), st.floats(0.05, 1.0))
def test_joint_moves_respect_every_limit_and_arrive_together(a0: float, a1: float, b0: float, b1: float,
                                                              scale: float) -> None:
    traj = joint_move({1: a0, 2: b0}, {1: a1, 2: b1}, LIMITS, T, scale)
    assert traj.final == {1: a1, 2: b1}
    # the start to 1e-9 rad, as the other checks here (an encoder count is about 8e-6 rad at the joint);
    # approx's default absolute tolerance at 0 is 1e-12, below the S-curve's rounding (4e-11 seen)
    assert traj.positions[0, 0] == pytest.approx(a0, abs=1e-9)
    assert traj.positions[0, 1] == pytest.approx(b0, abs=1e-9)
    for i, ax in enumerate(traj.axes):
        lim = LIMITS[ax]
        assert np.all(traj.positions[:, i] >= lim.lower - 1e-12) and np.all(traj.positions[:, i] <= lim.upper + 1e-12)
        assert np.max(np.abs(traj.velocities[:, i])) <= lim.velocity * scale * (1 + 1e-6)
        assert np.max(np.abs(traj.accelerations[:, i])) <= lim.acceleration * scale * (1 + 1e-6)
    # synchronised: both reach 99 % of their distance at the same sample
    for i, (s0, s1) in enumerate(((a0, a1), (b0, b1))):
        if abs(s1 - s0) > 1e-6:
            frac = (traj.positions[:, i] - s0) / (s1 - s0)
            assert abs(int(np.argmax(frac >= 0.5)) - traj.samples // 2) <= 2


def test_targets_beyond_the_joint_limits_are_refused() -> None:
    with pytest.raises(TrajectoryError, match=r"axis 1: target 2\.5 is beyond the joint limits -2\.\.2; refused"):
        joint_move({1: 0.0}, {1: 2.5}, LIMITS, T)
    with pytest.raises(TrajectoryError, match=r"axis 3: target -0\.01"):
        joint_move({3: 0.1}, {3: -0.01}, LIMITS, T)
    with pytest.raises(TrajectoryError, match="axis 9 does not exist"):
        joint_move({9: 0.0}, {9: 0.1}, LIMITS, T)
    with pytest.raises(TrajectoryError, match="step target 3"):
        step({1: 0.0}, {1: 3.0}, LIMITS, T, 1.0)
    with pytest.raises(TrajectoryError, match=r"non-finite|beyond"):
        joint_move({1: 0.0}, {1: math.nan}, LIMITS, T)


def test_pretest_catches_a_trajectory_that_leaves_the_limits_on_the_way() -> None:
    t = np.arange(0, 1.0, T)
    q = 1.5 * np.sin(2 * math.pi * t) * 1.5  # peaks at 2.25 > 2
    traj = Trajectory((1,), T, q.reshape(-1, 1), np.gradient(q, T).reshape(-1, 1), np.zeros((t.size, 1)))
    with pytest.raises(TrajectoryError, match=r"reaches -2\.25 at t = 0\.750 s, beyond the joint limits -2\.\.2"):
        traj.check(LIMITS)
    slow = Trajectory((1,), T, (0.5 * q).reshape(-1, 1), np.gradient(0.5 * q, T).reshape(-1, 1),
                      np.gradient(np.gradient(0.5 * q, T), T).reshape(-1, 1))
    with pytest.raises(TrajectoryError, match="needs velocity"):
        slow.check({1: JointLimits(-2, 2, 1.0, 100.0, 1e5)})


def test_scara_kinematics_round_trip() -> None:
    kin = ScaraKinematics()
    for q in ((0.3, 1.0, 0.1, 0.2), (-1.0, -2.0, 0.0, 1.0), (1.5, 0.4, 0.17, -3.0)):
        pose = kin.forward(q)
        back = kin.inverse(pose, elbow=q[1])
        assert back == pytest.approx(q, abs=1e-9)


def test_cartesian_line_and_refusals() -> None:
    start = (0.3, 1.0, 0.1, 0.0)
    kin = ScaraKinematics()
    goal = Pose(0.3, 0.35, 0.12, 0.5)
    traj = cartesian_move(start, goal, LIMITS, T)
    end = kin.forward(traj.positions[-1])
    assert (end.x, end.y, end.z, end.phi) == pytest.approx((goal.x, goal.y, goal.z, goal.phi), abs=1e-9)
    # the tool point stays on the straight line
    p0 = kin.forward(start)
    for row in traj.positions[:: max(1, traj.samples // 20)]:
        p = kin.forward(row)
        cross = (p.x - p0.x) * (goal.y - p0.y) - (p.y - p0.y) * (goal.x - p0.x)
        assert abs(cross) < 1e-9
    with pytest.raises(TrajectoryError, match="out of the SCARA's reach"):
        cartesian_move(start, Pose(0.9, 0.3, 0.1, 0.0), LIMITS, T)
    with pytest.raises(TrajectoryError, match=r"axis 3: the target pose needs 0\.3"):
        cartesian_move(start, Pose(0.3, 0.35, 0.3, 0.0), LIMITS, T)
    # a line tangent to the outer edge of the workspace passes the stretched-out arm (theta2 -> 0)
    near = kin.inverse(Pose(0.6499, -0.01, 0.1, 0.0), elbow=1.0)
    with pytest.raises(TrajectoryError, match="singularity"):
        cartesian_move(near, Pose(0.6499, 0.01, 0.1, 0.0), LIMITS, T)
