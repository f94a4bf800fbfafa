"""A move request from the host (the MMI) to the trajectory generator, through the VME region's request and
answer records (:data:`hil.memory.layout.VME_REQUEST`, :data:`~hil.memory.layout.VME_ANSWER`; docs/uniq.md,
"Commanding a running system").

The host writes the request record (kind, the axes taking part, targets or sine amplitudes, the system
file's limits and soft stops, a new request number); the trajectory generator takes it at its next 1 ms
instant, pre-tests it from the pose it is commanding and answers: playing, done, or refused with a reason.
This module is the records' codec and the plan (request + pose -> pre-tested :class:`Trajectory`), used by
both sides.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hil.errors import ConfigError
from hil.memory import layout as L
from hil.memory.addrmap import derive
from hil.memory.errors import LayoutError
from hil.memory.layout import MoveKind, MoveRefusal
from hil.vme.trajectory import Limits, PathKind, PathSpec, PretestError, Trajectory

_REQUEST, _ANSWER = derive(L.VME_REQUEST), derive(L.VME_ANSWER)
#: rad, m, Hz, s per count: the scale hil.memory.layout declares for every scaled field of the request and of
#: the answer but its ``start`` and ``end`` (:data:`PERIOD_LSB`)
MICRO: float = _REQUEST.field("target0").meta.scale
PERIOD_LSB: float = _ANSWER.field("start").meta.scale  # s per count of the answer's start and end
MAX_PATH = 120.0  # s: a longer path is refused (its pretest, 1 ms steps, would hold the module too long)
_U32 = (1 << 32) - 1
_I32 = (1 << 31) - 1


def record_view(mem: Any, index: int, decl: L.BlockDecl) -> Any:
    """The view of VME record ``index``, which the memory map places as ``decl`` (``L.VME_RECORDS``)."""
    view = mem.view(f"vme{index}")
    if view.spec.decl is not decl:
        raise LayoutError(f"VME record {index} is placed as {view.spec.decl.name!r}, not {decl.name!r}")
    return view


def _count(value: float, lo: int, hi: int, what: str) -> int:
    if not math.isfinite(value):
        raise ConfigError(f"{what}: {value!r} is not a finite number")
    n = round(value / MICRO)
    if not lo <= n <= hi:
        raise ConfigError(f"{what}: {value:g} is out of the request record's range")
    return n


@dataclass(frozen=True)
class MoveRequest:
    """One request. ``axes`` 1-based; ``targets``: per joint (JOINT, rad; a joint not in ``axes`` is held) or the
    wrist x, y, z (CARTESIAN, m); ``amplitude`` per joint (SINE, rad); ``limits`` and ``stops`` per joint."""

    kind: MoveKind
    axes: tuple[int, ...]
    number: int
    limits: tuple[Limits, ...]
    stops: tuple[tuple[float, float], ...]
    targets: tuple[float, ...] = (0.0, 0.0, 0.0)
    amplitude: tuple[float, ...] = (0.0, 0.0, 0.0)
    frequency: float = 0.0  # Hz
    duration: float = 0.0  # s: a sine's time at full amplitude; a line's least duration
    lead_in: int = 0  # whole sine periods

    def words(self) -> dict[str, Any]:
        """The request record's fields (ConfigError: a value the record cannot hold)."""
        w: dict[str, Any] = {"kind": int(self.kind), "axes": sum(1 << (a - 1) for a in self.axes),
                             "request": self.number & _U32, "frequency": _count(self.frequency, 0, _U32, "frequency"),
                             "duration": _count(self.duration, 0, _U32, "duration"), "lead_in": self.lead_in}
        for n in range(L.VME_AXES):
            lim, (lo, hi) = self.limits[n], self.stops[n]
            w |= {f"target{n}": _count(self.targets[n], -_I32, _I32, f"target of axis {n + 1}"),
                  f"amplitude{n}": _count(self.amplitude[n], -_I32, _I32, f"amplitude of axis {n + 1}"),
                  f"velocity{n}": _count(lim.velocity, 0, _U32, "velocity limit"),
                  f"acceleration{n}": _count(lim.acceleration, 0, _U32, "acceleration limit"),
                  f"jerk{n}": _count(lim.jerk, 0, _U32, "jerk limit"),
                  f"lower{n}": _count(lo, -_I32, _I32, "lower stop"),
                  f"upper{n}": _count(hi, -_I32, _I32, "upper stop")}
        return w

    @classmethod
    def of(cls, snap: Any) -> MoveRequest:
        """The request a record holds; PretestError(MALFORMED) when it is not one the generator can play."""
        def bad(why: str) -> PretestError:
            return PretestError(f"malformed request {int(snap.request)}: {why}", MoveRefusal.MALFORMED)

        try:
            kind = MoveKind(int(snap.kind))
        except ValueError:
            raise bad(f"unknown kind {int(snap.kind)}") from None
        mask = int(snap.axes)
        axes = tuple(n + 1 for n in range(L.VME_AXES) if mask >> n & 1)
        if kind is MoveKind.NONE or (kind is not MoveKind.CARTESIAN and (not axes or mask >> L.VME_AXES)):
            raise bad(f"kind {kind.name} with axes mask {mask:#x}")
        def per_axis(name: str) -> list[float]:
            return [getattr(snap, f"{name}{n}") * MICRO for n in range(L.VME_AXES)]

        limits = tuple(Limits(v, a, j) for v, a, j in zip(per_axis("velocity"), per_axis("acceleration"),
                                                          per_axis("jerk"), strict=True))
        if any(not (lim.velocity > 0 and lim.acceleration > 0 and lim.jerk > 0) for lim in limits):
            raise bad("a velocity, acceleration or jerk limit <= 0")
        stops = tuple(zip(per_axis("lower"), per_axis("upper"), strict=True))
        if any(lo >= hi for lo, hi in stops):
            raise bad("a lower stop at or above its upper stop")
        req = cls(kind, axes, int(snap.request), limits, stops,
                  tuple(per_axis("target")), tuple(per_axis("amplitude")),
                  snap.frequency * MICRO, snap.duration * MICRO, int(snap.lead_in))
        if kind is MoveKind.SINE and not (req.frequency > 0 and req.duration > 0):
            raise bad("a sine needs a frequency and a duration > 0")
        return req

    def plan(self, pose: Sequence[float], period: float) -> Trajectory:
        """The pre-tested path from ``pose`` (the 3 joints' commanded angles, at rest); PretestError if refused."""
        start = tuple(pose)
        if self.kind is MoveKind.JOINT:
            goal = tuple(self.targets[n] if n + 1 in self.axes else start[n] for n in range(L.VME_AXES))
            spec = PathSpec(PathKind.JOINT_LINE, start, goal, duration=self.duration)
        elif self.kind is MoveKind.CARTESIAN:
            spec = PathSpec(PathKind.CARTESIAN_LINE, start, tuple(self.targets), duration=self.duration)
        else:
            amp = tuple(self.amplitude[n] if n + 1 in self.axes else 0.0 for n in range(L.VME_AXES))
            spec = PathSpec(PathKind.JOINT_SINE, start, amplitude=amp, frequency=self.frequency,
                            duration=self.duration, lead_in=self.lead_in)
        try:
            traj = Trajectory(spec, self.limits, self.stops)
        except PretestError:
            raise
        except ConfigError as exc:  # the only one a valid record can still give: out of the arm's reach
            raise PretestError(str(exc), MoveRefusal.REACH if self.kind is MoveKind.CARTESIAN
                               else MoveRefusal.MALFORMED) from None
        if not traj.end <= MAX_PATH:
            raise PretestError(f"request {self.number}: the path would last {traj.end:.6g} s, over {MAX_PATH:g} s",
                               MoveRefusal.MALFORMED)
        try:
            traj.pretest(period)
        except PretestError:
            raise
        except (ConfigError, ValueError, ArithmeticError) as exc:  # the inverse kinematics leaving the reach
            raise PretestError(f"trajectory: {exc}", MoveRefusal.REACH) from None
        return traj


@dataclass(frozen=True)
class Answer:
    """The answer record, decoded (poses in rad, times in s of bus time)."""

    state: L.MoveState
    reason: MoveRefusal
    request: int
    axis: int
    start: float
    end: float
    value: float
    at: float
    start_pose: tuple[float, ...]
    end_pose: tuple[float, ...]

    @classmethod
    def of(cls, snap: Any) -> Answer:
        try:
            state, reason = L.MoveState(int(snap.state)), MoveRefusal(int(snap.reason))
        except ValueError:
            state, reason = L.MoveState.IDLE, MoveRefusal.NONE
        return cls(state, reason, int(snap.request), int(snap.axis), snap.start * PERIOD_LSB, snap.end * PERIOD_LSB,
                   snap.value * MICRO, snap.at * MICRO,
                   tuple(getattr(snap, f"from{n}") * MICRO for n in range(L.VME_AXES)),
                   tuple(getattr(snap, f"to{n}") * MICRO for n in range(L.VME_AXES)))

    def describe(self) -> str:
        return f"{self.state.name.lower()}" + (f" ({self.reason.name.lower()})" if self.reason else "")
