"""The host's trajectory generator (seed 002 §4.1, §4.3): smooth moves, pre-tested before anything moves.

Joint-space moves are rest-to-rest jerk-limited ("S-curve", seven segments) profiles, one common
time law for all moving joints so they start and arrive together: each joint i follows
``q_i(t) = q0_i + D_i s(t)`` where the unit profile ``s`` (0 to 1) is the fastest whose velocity,
acceleration and jerk, scaled by each |D_i|, respect every joint's limits.

Cartesian moves (the SCARA, :class:`ScaraKinematics`) follow a straight line of the tool point with
the same kind of profile along the path (Cartesian speed, acceleration and jerk limits), mapped to
the joints by inverse kinematics at every sample; the joint samples are then checked against the
joint limits, and if velocity, acceleration or jerk exceed them the move is slowed down until they
do not.

Every trajectory is pre-tested (:meth:`Trajectory.check`): all samples inside the joint limits, and
the velocity, acceleration and jerk of the sampled setpoints inside theirs. A move that is not
permissible raises :class:`TrajectoryError` before any setpoint is written: nothing moves.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hil.errors import ConfigError

TOLERANCE = 1e-6  # relative slack of the limit checks (floating-point round-off of the sampled profile)
MAX_SLOWDOWNS = 40
MIN_DISTANCE = 1e-9  # rad or m: a shorter move is no move (far below one encoder count)
SINGULAR_THETA2 = 0.05  # rad: a Cartesian line may not pass closer to the stretched-out arm


class TrajectoryError(ConfigError):
    """A move that is not permissible (beyond a joint limit, unreachable, too fast): nothing moved."""


@dataclass(frozen=True)
class JointLimits:
    """Limits of one joint, joint side (rad or m)."""

    lower: float
    upper: float
    velocity: float
    acceleration: float
    jerk: float

    @classmethod
    def of(cls, limits: object) -> JointLimits:
        """From anything with the same attribute names (e.g. :class:`hil.host.system.LimitConfig`)."""
        return cls(*(float(getattr(limits, n)) for n in ("lower", "upper", "velocity", "acceleration", "jerk")))


# ----------------------------------------------------------------------------------------------- profile


@dataclass(frozen=True)
class SCurve:
    """A rest-to-rest jerk-limited profile of ``distance`` (>= 0) as jerk segments (duration, jerk)."""

    distance: float
    segments: tuple[tuple[float, float], ...]

    @property
    def duration(self) -> float:
        return sum(d for d, _ in self.segments)

    @classmethod
    def plan(cls, distance: float, vmax: float, amax: float, jmax: float) -> SCurve:
        if distance < 0 or not (vmax > 0 and amax > 0 and jmax > 0):
            raise ValueError("distance must be >= 0 and the limits > 0")
        if distance == 0:
            return cls(0.0, ())

        def accel(v: float) -> tuple[float, float]:
            """(Tj, Ta): jerk time and whole acceleration time to reach v from rest."""
            if v * jmax >= amax * amax:
                tj = amax / jmax
                return tj, tj + v / amax
            tj = math.sqrt(v / jmax)
            return tj, 2 * tj

        tj, ta = accel(vmax)
        v = vmax
        if v * ta > distance:  # no cruise at vmax: find the peak velocity that just covers the distance
            lo, hi = 0.0, vmax
            for _ in range(200):
                mid = 0.5 * (lo + hi)
                if mid * accel(mid)[1] > distance:
                    hi = mid
                else:
                    lo = mid
            v = lo
            tj, ta = accel(v)
        if v <= 0.0:
            raise ValueError(f"no profile covers {distance!r} within the limits")
        tv = max(0.0, (distance - v * ta) / v)
        j = v / (tj * (ta - tj)) if ta > tj else 0.0  # exact jerk so the peak velocity is v
        tc = ta - 2 * tj
        segs = [(tj, j), (tc, 0.0), (tj, -j), (tv, 0.0), (tj, -j), (tc, 0.0), (tj, j)]
        return cls(distance, tuple((d, jj) for d, jj in segs if d > 0))

    def sample(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration at ``times`` (clamped to [0, duration])."""
        p = np.zeros_like(times, dtype=float)
        v = np.zeros_like(p)
        a = np.zeros_like(p)
        t0, p0, v0, a0 = 0.0, 0.0, 0.0, 0.0
        for dur, j in self.segments:
            mask = (times >= t0) & (times < t0 + dur)
            tau = times[mask] - t0
            p[mask] = p0 + v0 * tau + a0 * tau**2 / 2 + j * tau**3 / 6
            v[mask] = v0 + a0 * tau + j * tau**2 / 2
            a[mask] = a0 + j * tau
            p0, v0, a0 = p0 + v0 * dur + a0 * dur**2 / 2 + j * dur**3 / 6, v0 + a0 * dur + j * dur**2 / 2, a0 + j * dur
            t0 += dur
        p[times >= t0] = self.distance
        return p, v, a


# ----------------------------------------------------------------------------------------------- trajectory


@dataclass(frozen=True)
class Trajectory:
    """Setpoints per sample for some axes: ``positions[k, i]`` is axis ``axes[i]`` at ``k * period``."""

    axes: tuple[int, ...]
    period: float
    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    kind: str = "joint"

    @property
    def samples(self) -> int:
        return int(self.positions.shape[0])

    @property
    def duration(self) -> float:
        return (self.samples - 1) * self.period

    @property
    def final(self) -> dict[int, float]:
        return {ax: float(self.positions[-1, i]) for i, ax in enumerate(self.axes)}

    def check(self, limits: Mapping[int, JointLimits]) -> None:
        """Pre-test every sample; raise :class:`TrajectoryError` naming the first violation."""
        for i, ax in enumerate(self.axes):
            lim = limits[ax]
            q = self.positions[:, i]
            if not np.all(np.isfinite(q)):
                raise TrajectoryError(f"axis {ax}: the {self.kind} trajectory has non-finite setpoints; nothing moved")
            worst_lo, worst_hi = float(q.min()), float(q.max())
            if worst_lo < lim.lower - 1e-12 or worst_hi > lim.upper + 1e-12:
                bad = worst_lo if worst_lo < lim.lower else worst_hi
                k = int(np.argmin(q) if worst_lo < lim.lower else np.argmax(q))
                raise TrajectoryError(
                    f"axis {ax}: the {self.kind} trajectory reaches {bad:.6g} at t = {k * self.period:.3f} s, beyond "
                    f"the joint limits {lim.lower:g}..{lim.upper:g}; refused, nothing moved")
            if self.samples < 2:
                continue
            for what, series, bound in (("velocity", self.velocities[:, i], lim.velocity),
                                        ("acceleration", self.accelerations[:, i], lim.acceleration),
                                        ("jerk", np.diff(self.accelerations[:, i]) / self.period, lim.jerk)):
                peak = float(np.max(np.abs(series))) if series.size else 0.0
                slack = 1.0 + TOLERANCE if what != "jerk" else 1.05  # jerk from differences of a sampled profile
                if peak > bound * slack:
                    raise TrajectoryError(f"axis {ax}: the {self.kind} trajectory needs {what} {peak:.6g}, above the "
                                          f"limit {bound:g}; refused, nothing moved")


def _start_positions(start: Mapping[int, float], target: Mapping[int, float]) -> None:
    missing = sorted(set(target) - set(start))
    if missing:
        raise TrajectoryError(f"no start position for axes {missing}")


def _checked_targets(start: Mapping[int, float], target: Mapping[int, float], limits: Mapping[int, JointLimits],
                     what: str) -> tuple[int, ...]:
    """The axes of ``target``, sorted, once each exists, has a start and a finite target within its limits."""
    _start_positions(start, target)
    axes = tuple(sorted(target))
    for ax in axes:
        if ax not in limits:
            raise TrajectoryError(f"axis {ax} does not exist (axes: {', '.join(map(str, sorted(limits)))})")
        lim, q = limits[ax], float(target[ax])
        if not math.isfinite(q) or not lim.lower <= q <= lim.upper:
            raise TrajectoryError(f"axis {ax}: {what} {q:g} is beyond the joint limits {lim.lower:g}..{lim.upper:g}; "
                                  "refused, nothing moved")
    return axes


def joint_move(start: Mapping[int, float], target: Mapping[int, float], limits: Mapping[int, JointLimits],
               period: float, scale: float = 1.0) -> Trajectory:
    """A synchronised jerk-limited joint-space move of the axes in ``target`` from ``start``.

    ``scale`` (0 < scale <= 1) uses that fraction of every velocity, acceleration and jerk limit.
    The targets are checked against the joint limits first; the result is pre-tested.
    """
    if not 0 < scale <= 1:
        raise TrajectoryError(f"speed scale must be in (0, 1], got {scale}")
    axes = _checked_targets(start, target, limits, "target")
    for ax in axes:
        lim, q0 = limits[ax], float(start[ax])
        if not lim.lower - 1e-9 <= q0 <= lim.upper + 1e-9:
            raise TrajectoryError(f"axis {ax}: the start position {q0:g} is outside the joint limits "
                                  f"{lim.lower:g}..{lim.upper:g}; move it back by hand (servo off) first")
    dist = {ax: float(target[ax]) - float(start[ax]) for ax in axes}
    moving = [ax for ax in axes if abs(dist[ax]) > MIN_DISTANCE]
    if moving:
        vmax = min(limits[ax].velocity * scale / abs(dist[ax]) for ax in moving)
        amax = min(limits[ax].acceleration * scale / abs(dist[ax]) for ax in moving)
        jmax = min(limits[ax].jerk * scale / abs(dist[ax]) for ax in moving)
        unit = SCurve.plan(1.0, vmax, amax, jmax)
    else:
        unit = SCurve(0.0, ())
    n = max(1, math.ceil(unit.duration / period - 1e-9)) + 1
    times = np.arange(n) * period
    s, sd, sdd = unit.sample(times)
    if unit.distance == 0:
        s[:] = 1.0
    pos = np.column_stack([float(start[ax]) + dist[ax] * s for ax in axes])
    vel = np.column_stack([dist[ax] * sd for ax in axes])
    acc = np.column_stack([dist[ax] * sdd for ax in axes])
    pos[-1] = [float(target[ax]) for ax in axes]
    traj = Trajectory(axes, period, pos, vel, acc, "joint")
    traj.check(limits)
    return traj


def step(start: Mapping[int, float], target: Mapping[int, float], limits: Mapping[int, JointLimits],
         period: float, duration: float) -> Trajectory:
    """A step command: the setpoint jumps to ``target`` at t = 0 and stays for ``duration``.

    Only the targets are checked against the joint limits (a step has no velocity profile: it is
    the controller's test input, as in seed 000 §5).
    """
    axes = _checked_targets(start, target, limits, "step target")
    n = max(1, round(duration / period)) + 1
    pos = np.tile([float(target[ax]) for ax in axes], (n, 1))
    zeros = np.zeros_like(pos)
    return Trajectory(axes, period, pos, zeros, zeros.copy(), "step")


# ----------------------------------------------------------------------------------------------- SCARA


@dataclass(frozen=True)
class Pose:
    """SCARA tool pose: x, y (m, base frame), z = d3 (m, positive down), phi = tool angle (rad)."""

    x: float
    y: float
    z: float
    phi: float


@dataclass(frozen=True)
class ScaraKinematics:
    """Forward and inverse kinematics of the seed 000 SCARA (link lengths of Table 1)."""

    l1: float = 0.35
    l2: float = 0.3

    def forward(self, q: Sequence[float]) -> Pose:
        t1, t2, d3, t4 = (float(v) for v in q[:4])
        return Pose(self.l1 * math.cos(t1) + self.l2 * math.cos(t1 + t2),
                    self.l1 * math.sin(t1) + self.l2 * math.sin(t1 + t2), d3, t1 + t2 - t4)

    def inverse(self, pose: Pose, elbow: float = 1.0) -> tuple[float, float, float, float]:
        """Joint positions for ``pose``; ``elbow`` > 0 picks theta2 >= 0, < 0 theta2 <= 0."""
        r2 = pose.x * pose.x + pose.y * pose.y
        c2 = (r2 - self.l1**2 - self.l2**2) / (2 * self.l1 * self.l2)
        if c2 > 1 + 1e-12 or c2 < -1 - 1e-12:
            raise TrajectoryError(f"pose ({pose.x:.4g}, {pose.y:.4g}) m is out of the SCARA's reach "
                                  f"({abs(self.l1 - self.l2):g}..{self.l1 + self.l2:g} m from the base)")
        c2 = max(-1.0, min(1.0, c2))
        t2 = math.copysign(math.acos(c2), elbow if elbow != 0 else 1.0)
        t1 = math.atan2(pose.y, pose.x) - math.atan2(self.l2 * math.sin(t2), self.l1 + self.l2 * math.cos(t2))
        t4 = t1 + t2 - pose.phi
        return t1, t2, pose.z, t4


def cartesian_move(start_q: Sequence[float], target: Pose, limits: Mapping[int, JointLimits], period: float,
                   speed: float = 0.5, acceleration: float = 2.0, jerk: float = 20.0,
                   kinematics: ScaraKinematics | None = None) -> Trajectory:
    """A straight-line move of the SCARA's tool point from joint position ``start_q`` to ``target``.

    The path parameter follows an S-curve with the given Cartesian limits (m/s, m/s^2, m/s^3; the
    tool angle and z are interpolated along the same parameter). The joint samples are pre-tested;
    a move that needs more joint velocity, acceleration or jerk than allowed is slowed down until
    it fits, one that leaves the joint limits, the workspace or would flip the elbow is refused.
    """
    kin = kinematics or ScaraKinematics()
    if len(start_q) < 4:
        raise TrajectoryError("a SCARA Cartesian move needs the 4 joint positions to start from")
    p0 = kin.forward(start_q)
    elbow = 1.0 if start_q[1] >= 0 else -1.0
    delta = np.array([target.x - p0.x, target.y - p0.y, target.z - p0.z, target.phi - p0.phi])
    length = float(np.hypot(delta[0], delta[1]))
    # the path parameter runs over the longest of: the planar length, the z stroke, the tool rotation (in rad ~ m)
    span = max(length, abs(float(delta[2])), abs(float(delta[3])) * 0.1, 1e-12)
    axes = (1, 2, 3, 4)
    for ax in axes:
        if ax not in limits:
            raise TrajectoryError(f"a SCARA Cartesian move needs limits for axis {ax}")
    goal = kin.inverse(target, elbow)
    for ax, q in zip(axes, goal, strict=True):
        lim = limits[ax]
        if not lim.lower <= q <= lim.upper:
            raise TrajectoryError(f"axis {ax}: the target pose needs {q:.6g}, beyond the joint limits "
                                  f"{lim.lower:g}..{lim.upper:g}; refused, nothing moved")
    factor = 1.0
    last: TrajectoryError | None = None
    for _ in range(MAX_SLOWDOWNS):
        unit = SCurve.plan(1.0, speed * factor / span, acceleration * factor**2 / span, jerk * factor**3 / span)
        n = max(1, math.ceil(unit.duration / period - 1e-9)) + 1
        s, _, _ = unit.sample(np.arange(n) * period)
        pos = np.empty((n, 4))
        for k, sk in enumerate(s):
            pose = Pose(p0.x + delta[0] * sk, p0.y + delta[1] * sk, p0.z + delta[2] * sk, p0.phi + delta[3] * sk)
            qk = kin.inverse(pose, elbow)
            if abs(qk[1]) < SINGULAR_THETA2 and 0 < k < n - 1:
                raise TrajectoryError(f"the straight line passes within {SINGULAR_THETA2:g} rad of the SCARA's "
                                      "stretched-out singularity (theta2 = 0); refused, nothing moved: "
                                      "move in joint space instead")
            pos[k] = qk
        pos[:, 0] = np.unwrap(pos[:, 0])
        pos[:, 3] = np.unwrap(pos[:, 3])
        vel: np.ndarray = np.asarray(np.gradient(pos, period, axis=0)) if n > 1 else np.zeros_like(pos)
        acc: np.ndarray = np.asarray(np.gradient(vel, period, axis=0)) if n > 1 else np.zeros_like(pos)
        vel[0] = vel[-1] = 0.0
        acc[0] = acc[-1] = 0.0
        traj = Trajectory(axes, period, pos, vel, acc, "Cartesian")
        try:
            traj.check(limits)
            return traj
        except TrajectoryError as exc:
            if "beyond the joint limits" in str(exc) or "non-finite" in str(exc):
                raise
            last = exc
            factor *= 0.8
    raise TrajectoryError(f"{last}; even at {factor:.2g} of the Cartesian limits") from last
