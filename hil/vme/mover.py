"""The trajectory generator's plan on a running system: the command line's path first (``hil vme --path``),
then each move the host requests (:mod:`hil.vme.request`), taken at the module's own instant only.

At each period ``n`` (the trajectory's time ``n P``) the generator first marks a played move done, then looks
at the request record: a request number it has not answered yet is decoded, refused while a move plays
(``BUSY``: requests are not queued), else planned from the pose it commands now (at rest: a move only
starts from a hold, so the velocity is continuous) and pre-tested; accepted, the new path's time 0 is this
period, so the desired pose does not move in it. Every answer goes to the answer record, a refusal also
to the log (one line). The same request at the same bus time gives the same path: lock-step runs stay
bit-identical.

A restarted generator resumes from the two records: a move playing or done is planned again from the pose
and the period the answer holds (the same path, to the bit: the pose is the answer's rounded one in both
cases); after a refusal it holds the pose the answer names.
"""

from __future__ import annotations

import logging
import math
from typing import Any

from hil.memory import layout as L
from hil.memory.layout import MoveRefusal, MoveState
from hil.vme.request import MICRO, Answer, MoveRequest, record_view
from hil.vme.trajectory import PathKind, PathSpec, PretestError, Trajectory

log = logging.getLogger("hil.vme")
_I32 = (1 << 31) - 1


def _micro(value: float) -> int:
    return max(-_I32, min(_I32, round(value / MICRO))) if math.isfinite(value) else 0


class Mover:
    """The path the trajectory generator plays, and its answers to the host's requests."""

    def __init__(self, mem: Any, base: Trajectory, period: float) -> None:
        self.mem = mem
        self.period = period
        self.request_view = record_view(mem, L.VME_REQUEST_RECORD, L.VME_REQUEST)
        self.answer_view = record_view(mem, L.VME_ANSWER_RECORD, L.VME_ANSWER)
        self.base = self.plan = base
        self.origin = 0  # the period index of the plan's time 0
        self.steps = math.ceil(base.end / period - 1e-9)  # periods until it ends
        self.playing: MoveRequest | None = None  # the accepted request being played
        self.answer: dict[str, Any] = {}
        self.played: dict[str, Any] = {}  # the answer that accepted the move playing (its DONE repeats it)
        self.answered = 0
        self.refused = 0
        self._resume()

    # ------------------------------------------------------------------ the records
    def _request(self) -> Any | None:
        return self.request_view.read() if self.request_view.written() else None

    def _resume(self) -> None:
        req = self._request()
        if not self.answer_view.written():  # a fresh system: a request left in the record is not new
            self.answered = int(req.request) if req is not None else 0
            self._answer(MoveState.IDLE, self.answered)
            return
        ans = Answer.of(self.answer_view.read())
        self.answered = ans.request
        self.answer = {"state": int(ans.state), "reason": int(ans.reason), "request": ans.request}
        if ans.state is MoveState.IDLE:
            return
        start = round(ans.start / self.period)  # the answer holds the period index (1 ms periods)
        if ans.state in (MoveState.PLAYING, MoveState.DONE) and req is not None and int(req.request) == ans.request:
            try:
                move = MoveRequest.of(req)
                self._take(move, move.plan(ans.start_pose, self.period), start)
                self.playing = move if ans.state is MoveState.PLAYING else None
                self.played = self._words(MoveState.PLAYING, ans.request, start_pose=ans.start_pose,
                                          end_pose=ans.end_pose)
                log.info("trajectory: resumed request %d (%s) from its answer", ans.request, ans.state.name.lower())
                return
            except PretestError:
                pass
        self._hold(ans.end_pose)

    def _hold(self, pose: tuple[float, ...]) -> None:
        self.plan = Trajectory(PathSpec(PathKind.HOLD, pose), self.base.limits)
        self.origin, self.steps, self.playing = 0, 0, None

    def _take(self, move: MoveRequest, traj: Trajectory, n: int) -> None:
        self.plan, self.origin, self.playing = traj, n, move
        self.steps = math.ceil(traj.end / self.period - 1e-9)

    def _answer(self, state: MoveState, request: int, reason: MoveRefusal = MoveRefusal.NONE, axis: int = 0,
                value: float = 0.0, at: float = 0.0, start_pose: tuple[float, ...] | None = None,
                end_pose: tuple[float, ...] | None = None) -> None:
        self._write(self._words(state, request, reason, axis, value, at, start_pose, end_pose))

    def _write(self, words: dict[str, Any]) -> None:
        self.answer = words
        self.answer_view.overwrite(**words)

    def _words(self, state: MoveState, request: int, reason: MoveRefusal = MoveRefusal.NONE, axis: int = 0,
               value: float = 0.0, at: float = 0.0, start_pose: tuple[float, ...] | None = None,
               end_pose: tuple[float, ...] | None = None) -> dict[str, Any]:
        words: dict[str, Any] = {"state": int(state), "reason": int(reason), "request": request, "axis": axis,
                                 "value": _micro(value), "at": max(0, min((1 << 32) - 1, round(at / MICRO))),
                                 "start": max(0, self.origin), "end": max(0, self.origin + self.steps)}
        for n in range(L.VME_AXES):
            words[f"from{n}"] = _micro(start_pose[n]) if start_pose is not None else 0
            words[f"to{n}"] = _micro(end_pose[n]) if end_pose is not None else 0
        return words

    # ------------------------------------------------------------------ every period
    def time(self, n: int, t: float) -> float:
        """The plan's time at period ``n`` (``t``: the period's trajectory time, used as is for the base path)."""
        return t if self.plan is self.base else (n - self.origin) * self.period

    def pose(self, n: int, t: float) -> tuple[float, ...]:
        """The commanded pose at period ``n``, rounded to the records' micro-radian (a resumed plan's start)."""
        q = self.plan.at(self.time(n, t))[0]
        return tuple(round(v / MICRO) * MICRO for v in q)

    def poll(self, n: int, t: float) -> None:
        """Period ``n``: end a played move, then take a new request if there is one."""
        moving = n - self.origin < self.steps
        if self.playing is not None and not moving:
            self._write(self.played | {"state": int(MoveState.DONE)})  # (after a busy refusal too)
            log.info("trajectory: request %d done", self.playing.number)
            self.playing = None
        snap = self._request()
        if snap is None or int(snap.request) == self.answered:
            return
        number = self.answered = int(snap.request)
        held = self.pose(n, t) if not moving else self._end_pose()
        try:
            move = MoveRequest.of(snap)
            if moving:
                until = (self.origin + self.steps) * self.period
                raise PretestError(f"request {number}: a move is playing until t = {until:.3f} s (requests are not "
                                   "queued)", MoveRefusal.BUSY)
            traj = move.plan(held, self.period)
        except PretestError as exc:
            self.refused += 1
            log.warning("trajectory: request %d refused (%s): %s", number, exc.reason.name.lower(), exc)
            self._answer(MoveState.REFUSED, number, exc.reason, exc.joint, exc.value, exc.at, held, held)
            return
        self._take(move, traj, n)
        end = tuple(traj.at(traj.end)[0])
        log.info("trajectory: request %d accepted: %s, %.3f s", number, move.kind.name.lower(), traj.end)
        self.played = self._words(MoveState.PLAYING, number, start_pose=held, end_pose=end)
        self._write(self.played)

    def _end_pose(self) -> tuple[float, ...]:
        q = self.plan.at(self.plan.end)[0]
        return tuple(round(v / MICRO) * MICRO for v in q)
