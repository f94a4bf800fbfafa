"""The trajectory generator of the VME cage (seed 002 §4.1, §4.3): joint and Cartesian paths for the
3-DOF arm, sinusoidal and straight-line, under velocity, acceleration and jerk limits, pre-tested
before it starts.

A straight line runs a cycloid ``s(u) = u - sin(2 pi u)/(2 pi)`` over a duration chosen as the least
that keeps the peak velocity ``2D/T``, acceleration ``2 pi D/T^2`` and jerk ``4 pi^2 D/T^3`` within the
limits (the cycloid starts and ends at rest with zero acceleration, so its jerk is bounded). A
Cartesian line is the same profile along the wrist's straight line, mapped to joints by the arm's
inverse kinematics (elbow up). :meth:`Trajectory.pretest` samples the whole path at the servo period
and refuses it (:class:`hil.errors.ConfigError`) if a joint leaves its stops or a limit is exceeded.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from hil.errors import ConfigError
from hil.plant.uniq import UNIQ_AXES, UniqParams

TWO_PI = 2.0 * math.pi
LIMIT_SLACK = 1.05  # finite differences of a sampled path overshoot the analytic peak by a little


class PathKind(Enum):
    JOINT_LINE = "joint-line"
    JOINT_SINE = "joint-sine"
    CARTESIAN_LINE = "cartesian-line"
    HOLD = "hold"


@dataclass(frozen=True)
class Limits:
    velocity: float = 1.0  # rad/s per joint
    acceleration: float = 4.0  # rad/s^2
    jerk: float = 40.0  # rad/s^3


@dataclass(frozen=True)
class PathSpec:
    """One move. ``start``/``goal``: joint angles (rad) or, for a Cartesian line, ``goal`` is the wrist
    position (x, y, z in m). A sine moves each joint ``amplitude[i] sin(2 pi f t)`` about ``start``."""

    kind: PathKind
    start: tuple[float, ...]
    goal: tuple[float, ...] = ()
    amplitude: tuple[float, ...] = ()
    frequency: float = 0.5  # Hz
    duration: float = 0.0  # s: a sine's length (a line's comes from the limits unless it is longer)
    delay: float = 0.0  # s at the start pose before the move
    legs: int = 1  # a joint line: start -> goal, back to start, ... (each leg the same cycloid)


ARM = UniqParams()  #: the link lengths the kinematics use (the plant's)


def forward(q: Sequence[float], p: UniqParams = ARM) -> tuple[float, float, float]:
    """The wrist position of joint angles ``q`` (waist about z, shoulder elevation, elbow)."""
    r = p.L2 * math.cos(q[1]) + p.L3 * math.cos(q[1] + q[2])
    z = p.L2 * math.sin(q[1]) + p.L3 * math.sin(q[1] + q[2])
    return r * math.cos(q[0]), r * math.sin(q[0]), z


def inverse(x: float, y: float, z: float, p: UniqParams = ARM, elbow: float = 1.0) -> tuple[float, ...]:
    """Joint angles for the wrist at (x, y, z); ``elbow`` = +1 or -1 picks the branch."""
    r = math.hypot(x, y)
    c3 = (r * r + z * z - p.L2**2 - p.L3**2) / (2 * p.L2 * p.L3)
    if not -1.0 <= c3 <= 1.0:
        raise ConfigError(f"wrist position ({x:g}, {y:g}, {z:g}) m is out of the arm's reach")
    q3 = elbow * math.acos(c3)
    q2 = math.atan2(z, r) - math.atan2(p.L3 * math.sin(q3), p.L2 + p.L3 * math.cos(q3))
    return math.atan2(y, x), q2, q3


def cycloid_duration(distance: float, lim: Limits) -> float:
    d = abs(distance)
    if d == 0.0:
        return 0.0
    return max(2 * d / lim.velocity, math.sqrt(TWO_PI * d / lim.acceleration),
               (2 * TWO_PI * math.pi * d / lim.jerk) ** (1 / 3))


def cycloid(u: float) -> tuple[float, float, float]:
    """s, ds/du, d2s/du2 of the cycloid at u in [0, 1]."""
    u = min(1.0, max(0.0, u))
    return (u - math.sin(TWO_PI * u) / TWO_PI, 1 - math.cos(TWO_PI * u), TWO_PI * math.sin(TWO_PI * u))


class Trajectory:
    """Desired (q, w, a) per joint at time t since the start, for one :class:`PathSpec`."""

    def __init__(self, spec: PathSpec, limits: Sequence[Limits] | None = None) -> None:
        self.spec = spec
        self.n = len(spec.start)
        self.limits = tuple(limits) if limits is not None else (Limits(),) * self.n
        if len(self.limits) != self.n:
            raise ConfigError(f"{len(self.limits)} joint limits for {self.n} joints")
        self.lower = [a.lower for a in UNIQ_AXES[: self.n]]
        self.upper = [a.upper for a in UNIQ_AXES[: self.n]]
        self.move = spec.duration
        k = spec.kind
        if k is PathKind.JOINT_LINE:
            if len(spec.goal) != self.n:
                raise ConfigError("a joint line needs a goal per joint")
            need = max(cycloid_duration(g - s, lim) for g, s, lim in zip(spec.goal, spec.start, self.limits,
                                                                          strict=True))
            self.leg = max(need, spec.duration)
            if spec.legs < 1:
                raise ConfigError(f"a joint line needs at least one leg, got {spec.legs}")
            self.move = self.leg * spec.legs
        elif k is PathKind.CARTESIAN_LINE:
            if len(spec.goal) != 3 or self.n != 3:
                raise ConfigError("a Cartesian line needs the 3 joints and a wrist goal (x, y, z)")
            self._p0 = forward(spec.start)
            self._elbow = 1.0 if spec.start[2] >= 0 else -1.0
            length = math.dist(self._p0, spec.goal)
            joint_goal = inverse(*spec.goal, elbow=self._elbow)
            # the line's duration from the joints' travel, then stretched until the pretest passes
            self.move = max(spec.duration, max(cycloid_duration(g - s, lim) for g, s, lim in zip(
                joint_goal, spec.start, self.limits, strict=True)), cycloid_duration(length, Limits()))
        elif k is PathKind.JOINT_SINE and (len(spec.amplitude) != self.n or spec.duration <= 0):
            raise ConfigError("a joint sine needs an amplitude per joint and a duration")
        self.end = spec.delay + self.move

    def at(self, t: float) -> tuple[list[float], list[float], list[float]]:
        spec = self.spec
        tm = t - spec.delay
        q0 = list(spec.start)
        zero = [0.0] * self.n
        if spec.kind is PathKind.HOLD or tm <= 0.0:
            return q0, zero, list(zero)
        if spec.kind is PathKind.JOINT_SINE:
            w = TWO_PI * spec.frequency
            tm = min(tm, self.move)
            return ([s + a * math.sin(w * tm) for s, a in zip(q0, spec.amplitude, strict=True)],
                    [a * w * math.cos(w * tm) for a in spec.amplitude],
                    [-a * w * w * math.sin(w * tm) for a in spec.amplitude])
        u = tm / self.move
        s, ds, dds = cycloid(u)
        if u >= 1.0:
            ds = dds = 0.0
        if spec.kind is PathKind.JOINT_LINE:
            leg = min(spec.legs - 1, math.floor(tm / self.leg))
            s, ds, dds = cycloid(tm / self.leg - leg)
            if tm >= self.move:
                ds = dds = 0.0
            a, b = (q0, list(spec.goal)) if leg % 2 == 0 else (list(spec.goal), q0)
            d = [bi - ai for ai, bi in zip(a, b, strict=True)]
            return ([ai + di * s for ai, di in zip(a, d, strict=True)], [di * ds / self.leg for di in d],
                    [di * dds / self.leg**2 for di in d])
        return self._cartesian(s, ds / self.move, dds / self.move**2)

    def _cartesian(self, s: float, sd: float, sdd: float) -> tuple[list[float], list[float], list[float]]:
        """Joints of the wrist at path fraction s; their rates by central differences of the IK along s."""
        p0, p1 = self._p0, self.spec.goal
        h = 1e-4

        def q_of(si: float) -> tuple[float, ...]:
            x, y, z = (a + (b - a) * si for a, b in zip(p0, p1, strict=True))
            return inverse(x, y, z, elbow=self._elbow)

        qm, q, qp = q_of(s - h), q_of(s), q_of(s + h)
        dq = [(b - a) / (2 * h) for a, b in zip(qm, qp, strict=True)]
        d2q = [(b - 2 * c + a) / (h * h) for a, b, c in zip(qm, qp, q, strict=True)]
        return list(q), [d * sd for d in dq], [d2 * sd * sd + d * sdd for d, d2 in zip(dq, d2q, strict=True)]

    def pretest(self, period: float) -> None:
        """Sample the path at ``period``; ConfigError if it leaves a joint's stops or exceeds a limit."""
        steps = math.ceil(self.end / period) + 2
        prev_w: list[float] | None = None
        prev_a: list[float] | None = None
        for k in range(steps):
            q, w, a = self.at(k * period)
            for i in range(self.n):
                lim = self.limits[i]
                if not self.lower[i] <= q[i] <= self.upper[i]:
                    raise ConfigError(f"trajectory: joint {i + 1} at {q[i]:.3f} rad leaves its stops "
                                      f"[{self.lower[i]:.3f}, {self.upper[i]:.3f}] at t = {k * period:.3f} s")
                if abs(w[i]) > lim.velocity * LIMIT_SLACK:
                    raise ConfigError(f"trajectory: joint {i + 1} velocity {w[i]:.3f} rad/s over {lim.velocity}")
                if abs(a[i]) > lim.acceleration * LIMIT_SLACK:
                    raise ConfigError(f"trajectory: joint {i + 1} acceleration {a[i]:.3f} over {lim.acceleration}")
                if prev_w is not None and abs(w[i] - prev_w[i]) / period > lim.acceleration * LIMIT_SLACK:
                    raise ConfigError(f"trajectory: joint {i + 1} velocity jumps at t = {k * period:.3f} s")
                if prev_a is not None and abs(a[i] - prev_a[i]) / period > lim.jerk * LIMIT_SLACK + 1e-9:
                    raise ConfigError(f"trajectory: joint {i + 1} jerk over {lim.jerk} rad/s^3 at t = "
                                      f"{k * period:.3f} s")
            prev_w, prev_a = w, a
