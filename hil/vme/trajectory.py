"""The trajectory generator of the VME cage (seed 002 §4.1, §4.3): joint and Cartesian paths for the
3-DOF arm, sinusoidal and straight-line, under velocity, acceleration and jerk limits, pre-tested
before it starts.

A straight line runs a cycloid ``s(u) = u - sin(2 pi u)/(2 pi)`` over a duration chosen as the least
that keeps the peak velocity ``2D/T``, acceleration ``2 pi D/T^2`` and jerk ``4 pi^2 D/T^3`` within the
limits (the cycloid starts and ends at rest with zero acceleration, so its jerk is bounded). A
Cartesian line is the same profile along the wrist's straight line, mapped to joints by the arm's
inverse kinematics (elbow up). :meth:`Trajectory.pretest` samples the whole path at the servo period
and refuses it (:class:`PretestError`, a :class:`hil.errors.ConfigError` with the reason's code) if a joint
leaves its stops or a limit is exceeded.

A sine ``s + A sin(2 pi f t)`` starts moving at full velocity ``2 pi f A``: a velocity step the pretest refuses.
With a lead-in of ``N`` whole periods its amplitude is ramped in by the quintic smoothstep ``r(u) = 10u^3 -
15u^4 + 6u^5`` (r, r', r'' zero at u = 0: the path leaves rest with zero velocity, acceleration and jerk) and
ramped out the same way at the end, so it also ends at rest at ``s``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from hil.errors import ConfigError
from hil.memory.layout import MoveRefusal
from hil.plant.uniq import UNIQ_AXES, UniqParams

TWO_PI = 2.0 * math.pi
LIMIT_SLACK = 1.05  # finite differences of a sampled path overshoot the analytic peak by a little


class PretestError(ConfigError):
    """The pretest refused a path: ``reason`` (the answer record's code), the joint (1-based), the value, where."""

    def __init__(self, message: str, reason: MoveRefusal, joint: int = 0, value: float = 0.0, at: float = 0.0) -> None:
        super().__init__(message)
        self.reason, self.joint, self.value, self.at = reason, joint, value, at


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
    lead_in: int = 0  # a sine: whole periods of amplitude ramp in (and out); 0: none (it starts at full velocity)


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


def smoothstep(u: float) -> tuple[float, float, float]:
    """r, dr/du, d2r/du2 of the quintic ramp 0 -> 1 over u in [0, 1] (zero slope and curvature at both ends)."""
    u = min(1.0, max(0.0, u))
    return u**3 * (10 - 15 * u + 6 * u * u), 30 * u * u * (1 - u) ** 2, 60 * u * (1 - u) * (1 - 2 * u)


class Trajectory:
    """Desired (q, w, a) per joint at time t since the start, for one :class:`PathSpec`."""

    def __init__(self, spec: PathSpec, limits: Sequence[Limits] | None = None,
                 stops: Sequence[tuple[float, float]] | None = None) -> None:
        """``stops``: (lower, upper) per joint, kept within the arm's own (hil.plant.uniq's)."""
        self.spec = spec
        self.n = len(spec.start)
        self.limits = tuple(limits) if limits is not None else (Limits(),) * self.n
        if len(self.limits) != self.n:
            raise ConfigError(f"{len(self.limits)} joint limits for {self.n} joints")
        self.lower = [a.lower for a in UNIQ_AXES[: self.n]]
        self.upper = [a.upper for a in UNIQ_AXES[: self.n]]
        if stops is not None:
            self.lower = [max(a, lo) for a, (lo, _) in zip(self.lower, stops, strict=True)]
            self.upper = [min(b, hi) for b, (_, hi) in zip(self.upper, stops, strict=True)]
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
        elif k is PathKind.JOINT_SINE:
            if len(spec.amplitude) != self.n or spec.duration <= 0 or not spec.frequency > 0 or spec.lead_in < 0:
                raise ConfigError("a joint sine needs an amplitude per joint, a duration, a frequency > 0 and a "
                                  "lead-in of 0 or more periods")
            if spec.lead_in:  # whole periods: the ramps and the full-amplitude part
                self.ramp = spec.lead_in / spec.frequency
                self.body = math.ceil(spec.duration * spec.frequency - 1e-9) / spec.frequency
                self.move = 2 * self.ramp + self.body
        self.end = spec.delay + self.move

    def at(self, t: float) -> tuple[list[float], list[float], list[float]]:
        spec = self.spec
        tm = t - spec.delay
        q0 = list(spec.start)
        zero = [0.0] * self.n
        if spec.kind is PathKind.HOLD or tm <= 0.0:
            return q0, zero, list(zero)
        if spec.kind is PathKind.JOINT_SINE and spec.lead_in:
            return self._sine_lead_in(tm)
        if spec.kind is PathKind.JOINT_SINE:
            w = TWO_PI * spec.frequency
            tm = min(tm, self.move)
            return ([s + a * math.sin(w * tm) for s, a in zip(q0, spec.amplitude, strict=True)],
                    [a * w * math.cos(w * tm) for a in spec.amplitude],
                    [-a * w * w * math.sin(w * tm) for a in spec.amplitude])
        if spec.kind is PathKind.JOINT_LINE:
            leg = min(spec.legs - 1, math.floor(tm / self.leg))
            s, ds, dds = cycloid(tm / self.leg - leg)
            if tm >= self.move:
                ds = dds = 0.0
            a, b = (q0, list(spec.goal)) if leg % 2 == 0 else (list(spec.goal), q0)
            d = [bi - ai for ai, bi in zip(a, b, strict=True)]
            return ([ai + di * s for ai, di in zip(a, d, strict=True)], [di * ds / self.leg for di in d],
                    [di * dds / self.leg**2 for di in d])
        u = tm / self.move  # the Cartesian line: one cycloid over the whole move
        s, ds, dds = cycloid(u)
        if u >= 1.0:
            ds = dds = 0.0
        return self._cartesian(s, ds / self.move, dds / self.move**2)

    def _sine_lead_in(self, tm: float) -> tuple[list[float], list[float], list[float]]:
        """The sine times the ramp r(t): q = s + A r sin(wt), its rates by the product rule."""
        spec, q0 = self.spec, list(self.spec.start)
        if tm >= self.move:
            return q0, [0.0] * self.n, [0.0] * self.n
        if tm < self.ramp:
            r, dr, ddr = smoothstep(tm / self.ramp)
            dr, ddr = dr / self.ramp, ddr / self.ramp**2
        elif tm < self.ramp + self.body:
            r, dr, ddr = 1.0, 0.0, 0.0
        else:
            r, dr, ddr = smoothstep((self.move - tm) / self.ramp)
            dr, ddr = -dr / self.ramp, ddr / self.ramp**2
        w = TWO_PI * spec.frequency
        sn, cs = math.sin(w * tm), math.cos(w * tm)
        amp = spec.amplitude
        return ([s + a * r * sn for s, a in zip(q0, amp, strict=True)],
                [a * (dr * sn + r * w * cs) for a in amp],
                [a * (ddr * sn + 2 * dr * w * cs - r * w * w * sn) for a in amp])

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
                t, j = k * period, i + 1
                if not (math.isfinite(q[i]) and self.lower[i] <= q[i] <= self.upper[i]):
                    raise PretestError(f"trajectory: joint {j} at {q[i]:.3f} rad leaves its stops "
                                       f"[{self.lower[i]:.3f}, {self.upper[i]:.3f}] at t = {t:.3f} s",
                                       MoveRefusal.STOPS, j, q[i], t)
                if abs(w[i]) > lim.velocity * LIMIT_SLACK:
                    raise PretestError(f"trajectory: joint {j} velocity {w[i]:.3f} rad/s over {lim.velocity} at "
                                       f"t = {t:.3f} s", MoveRefusal.VELOCITY, j, w[i], t)
                if abs(a[i]) > lim.acceleration * LIMIT_SLACK:
                    raise PretestError(f"trajectory: joint {j} acceleration {a[i]:.3f} rad/s^2 over "
                                       f"{lim.acceleration} at t = {t:.3f} s", MoveRefusal.ACCELERATION, j, a[i], t)
                if prev_w is not None and abs(w[i] - prev_w[i]) / period > lim.acceleration * LIMIT_SLACK:
                    raise PretestError(f"trajectory: joint {j} velocity jumps by {w[i] - prev_w[i]:.3f} rad/s at "
                                       f"t = {t:.3f} s", MoveRefusal.CONTINUITY, j, w[i] - prev_w[i], t)
                if prev_a is not None and abs(a[i] - prev_a[i]) / period > lim.jerk * LIMIT_SLACK + 1e-9:
                    raise PretestError(f"trajectory: joint {j} jerk {(a[i] - prev_a[i]) / period:.1f} rad/s^3 over "
                                       f"{lim.jerk} at t = {t:.3f} s", MoveRefusal.JERK, j,
                                       (a[i] - prev_a[i]) / period, t)
            prev_w, prev_a = w, a
