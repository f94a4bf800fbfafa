"""``hil host move`` on a running seed 002 system (``hil up uniq``; hil/cli/host.py dispatches here): the host,
the paper's MMI (§4.3), hands the move to the trajectory generator module (``vme-trajectory``) through the VME
region's request record and waits in bus time for its answer (:mod:`hil.vme.request`, :mod:`hil.vme.mover`;
docs/uniq.md, "Commanding a running system").

The request carries the system file's limits of every axis (``[axis.limits]``: velocity, acceleration and
jerk, times ``--scale``; the soft stops). The generator pre-tests the path from the pose it commands and
refuses it (nothing moves; one line here, exit 1) or plays it; the move succeeds when, within ``--timeout``
s of bus time after its end and ``--settle``, every axis is within ``--tolerance`` of the end pose and none
went beyond its soft stops on the way (as the seed 000 move).
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hil.errors import ConfigError
from hil.host.session import Host, HostError
from hil.host.system import System
from hil.memory import layout as L
from hil.memory.layout import MoveKind, MoveRefusal, MoveState
from hil.vme.request import Answer, MoveRequest, record_view
from hil.vme.split import ModuleKind, Records
from hil.vme.trajectory import Limits

ANSWER_TIMEOUT = 1.0  # s of bus time for the generator to answer (it looks every 1 ms)
_UNITS = {MoveRefusal.VELOCITY: ("velocity", "rad/s"), MoveRefusal.ACCELERATION: ("acceleration", "rad/s^2"),
          MoveRefusal.JERK: ("jerk", "rad/s^3"), MoveRefusal.CONTINUITY: ("a velocity step", "rad/s")}


@dataclass(frozen=True)
class Move:
    """What the command line asks (before the request number is known)."""

    kind: MoveKind
    axes: tuple[int, ...]
    targets: tuple[float, ...] = (0.0, 0.0, 0.0)
    amplitude: tuple[float, ...] = (0.0, 0.0, 0.0)
    frequency: float = 0.0
    duration: float = 0.0
    lead_in: int = 0


def joint_move(system: System, targets: dict[int, float]) -> Move:
    _axes_exist(system, targets)
    return Move(MoveKind.JOINT, tuple(sorted(targets)),
                tuple(targets.get(n + 1, 0.0) for n in range(L.VME_AXES)))


def cartesian_move(text: str) -> Move:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--cartesian {text!r}: a uniq system's wrist goal is X,Y,Z (m)") from None
    return Move(MoveKind.CARTESIAN, (1, 2, 3), (x, y, z))


def sine_move(system: System, amplitudes: str, frequency: float, duration: float, lead_in: int) -> Move:
    try:
        amp = tuple(float(v) for v in amplitudes.split(","))
    except ValueError:
        raise ConfigError(f"--sine {amplitudes!r}: expected one amplitude per axis, e.g. 0,0,0.2 (rad)") from None
    if len(amp) != len(system.axes):
        raise ConfigError(f"--sine {amplitudes!r}: expected {len(system.axes)} amplitudes, one per axis (rad)")
    if not (frequency > 0 and duration > 0 and lead_in >= 1):
        raise ConfigError(f"a sine needs --frequency > 0, --duration > 0 and --lead-in >= 1 whole periods (got "
                          f"{frequency:g} Hz, {duration:g} s, {lead_in})")
    axes = tuple(a.axis for a, v in zip(system.axes, amp, strict=True) if v != 0.0)
    if not axes:
        raise ConfigError(f"--sine {amplitudes!r}: every amplitude is 0")
    full = {a.axis: v for a, v in zip(system.axes, amp, strict=True)}
    return Move(MoveKind.SINE, axes, amplitude=tuple(full.get(n + 1, 0.0) for n in range(L.VME_AXES)),
                frequency=frequency, duration=duration, lead_in=lead_in)


def _axes_exist(system: System, targets: dict[int, float]) -> None:
    have = {a.axis for a in system.axes}
    if missing := sorted(set(targets) - have):
        raise ConfigError(f"axis {missing[0]} does not exist (axes: {', '.join(map(str, sorted(have)))})")


def request(system: System, move: Move, number: int, scale: float) -> MoveRequest:
    """The request record's content: the move, the system file's limits (times ``scale``) and soft stops."""
    if not 0 < scale <= 1:
        raise ConfigError(f"--scale must be in (0, 1], got {scale:g}")
    lims = {a.axis: a.limits for a in system.axes}
    limits = tuple(Limits(lims[n].velocity * scale, lims[n].acceleration * scale, lims[n].jerk * scale)
                   for n in range(1, L.VME_AXES + 1))
    stops = tuple((float(lims[n].lower), float(lims[n].upper)) for n in range(1, L.VME_AXES + 1))
    return MoveRequest(move.kind, move.axes, number, limits, stops, move.targets, move.amplitude, move.frequency,
                       move.duration, move.lead_in)


def refusal(ans: Answer, req: MoveRequest) -> str:
    """The one line that says why the generator refused."""
    r, j = ans.reason, ans.axis
    if r is MoveRefusal.BUSY:
        return "a move is playing (requests are not queued): try again when it is done"
    if r is MoveRefusal.STOPS:
        lo, hi = req.stops[j - 1]
        return (f"axis {j} would reach {ans.value:.4f} rad at t = {ans.at:.3f} s of the path, beyond its stops "
                f"{lo:g}..{hi:g} (the system file's within the arm's)")
    if r in _UNITS:
        what, unit = _UNITS[r]
        lim = req.limits[j - 1]
        limit = {MoveRefusal.VELOCITY: lim.velocity, MoveRefusal.JERK: lim.jerk}.get(r, lim.acceleration)
        return (f"axis {j} would need {what} {ans.value:.4g} {unit} at t = {ans.at:.3f} s of the path, over its "
                f"limit ({limit:g}{'' if r is not MoveRefusal.CONTINUITY else ' rad/s^2'})")
    if r is MoveRefusal.REACH:
        return "the wrist goal (or the line to it) is out of the arm's reach"
    return f"the request is not one the generator can play ({r.name.lower()}; vme-trajectory's log says why)"


def run(host: Host, move: Move, *, scale: float = 1.0, settle: float = 0.2, tolerance: float = 0.005,
        timeout: float = 2.0) -> dict[str, Any]:
    """Request ``move``, wait for it in bus time and check the arrival. ConfigError: refused (nothing moved);
    HostError: no answer, or not arrived within the tolerance (the outcome's ``problems``)."""
    mem, system = host.mem, host.system
    axes = tuple(a.axis for a in system.axes)
    records = Records(mem, [a - 1 for a in axes])
    req_view = record_view(mem, L.VME_REQUEST_RECORD, L.VME_REQUEST)
    ans_view = record_view(mem, L.VME_ANSWER_RECORD, L.VME_ANSWER)
    host.tick()
    if not ans_view.written():
        raise HostError(f"system {system.name!r}: the trajectory generator's answer record does not check (torn: "
                        "was vme-trajectory killed while writing it?)")
    last = Answer.of(ans_view.read()).request
    sent = int(req_view.read().request) if req_view.written() else 0
    req = request(system, move, max(last, sent) + 1, scale)
    words = req.words()
    req_view.overwrite(**words)

    def answer() -> Answer | None:
        a = Answer.of(ans_view.read())
        return a if a.request == req.number and a.state is not MoveState.IDLE else None

    host.run_until(lambda: answer() is not None, ANSWER_TIMEOUT, "the trajectory generator's answer")
    ans = answer()
    assert ans is not None
    if ans.state is MoveState.REFUSED:
        raise ConfigError(f"move refused by the trajectory generator: {refusal(ans, req)}; nothing moved")

    def positions() -> list[float]:
        got = records.read(ModuleKind.IO, "q")
        return got[0] if got is not None else [float("nan")] * len(axes)

    start = positions()
    seen = [(q, q) for q in start]
    worst = [0.0] * len(axes)  # max |desired - actual| while it plays (the controller's record, one period)

    def watch(h: Host) -> None:
        for k, q in enumerate(positions()):
            seen[k] = (min(seen[k][0], q), max(seen[k][1], q))
        got = records.read(ModuleKind.CONTROLLER, "q", "qd")
        if got is not None:
            for k, (q, qd) in enumerate(zip(*got, strict=True)):
                worst[k] = max(worst[k], abs(qd - q))

    target = ans.end_pose
    host.add_hook(watch)
    try:
        host.run_until(lambda: (a := answer()) is not None and a.state is MoveState.DONE,
                       ans.end - host.instant + ANSWER_TIMEOUT, "the end of the move")
        host.run(settle)
        with contextlib.suppress(HostError):  # not arrived: reported per axis below
            host.run_until(lambda: all(abs(q - target[a - 1]) <= tolerance for a, q in zip(axes, positions(),
                                                                                             strict=True)),
                           timeout, "arrival")
    finally:
        host.remove_hook(watch)
    return outcome(system, req, ans, positions(), start, seen, worst, tolerance, settle + timeout)


def outcome(system: System, req: MoveRequest, ans: Answer, now: Sequence[float], start: Sequence[float],
            seen: Sequence[tuple[float, float]], worst: Sequence[float], tolerance: float,
            after: float) -> dict[str, Any]:
    """Per axis: target (the path's end pose), position, error, lowest/highest, max tracking error; problems."""
    out: dict[str, Any] = {"axes": {}, "kind": req.kind.name.lower(), "request": req.number,
                           "duration": ans.end - ans.start, "tolerance": tolerance, "problems": []}
    for k, ax in enumerate(system.axes):
        a, lim = ax.axis, ax.limits
        q, tgt = now[k], ans.end_pose[a - 1]
        err = q - tgt
        lo, hi = seen[k]
        arrived = abs(err) <= tolerance
        inside = min(lim.lower, start[k]) <= lo and hi <= max(lim.upper, start[k])
        out["axes"][str(a)] = {"target": tgt, "position": q, "error": err, "lowest": lo, "highest": hi,
                               "max_tracking_error": worst[k], "within_tolerance": arrived,
                               "inside_soft_limits": inside}
        if not arrived:
            out["problems"].append(f"axis {a} is {abs(err):.4f} from its target {tgt:.4f} (tolerance {tolerance:g}) "
                                   f"{after:g} s after the trajectory")
        if not inside:
            out["problems"].append(f"axis {a} went to {lo if lo < lim.lower else hi:.4f} on the way, beyond its "
                                   f"soft limits {lim.lower:g}..{lim.upper:g}")
    out["ok"] = not out["problems"]
    return out


def lines(out: dict[str, Any]) -> list[str]:
    rows = [f"axis {a}: target {r['target']:.4f}, at {r['position']:.4f} (error {r['error']:+.4f}), max tracking "
            f"error {r['max_tracking_error']:.4f}" for a, r in out["axes"].items()]
    if out["ok"]:
        rows.append(f"moved ({out['kind']}, request {out['request']}) in {out['duration']:.3f} s, each axis within "
                    f"{out['tolerance']:g} of its target")
    return rows


