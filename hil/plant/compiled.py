"""The plant's periods in hil/plant/_loop.c: :class:`CompiledPlantLoop` runs PlantProcess's steps there.

Where it holds, a lock-step plant spends its periods in C: on its own ring-transport bus, every driven axis
with its torque (no brake engaged by this process, no drive lost). :meth:`CompiledPlantLoop.run` checks that
before each batch, sets the loop's constants and state from the Python objects, runs up to 256 periods and
copies the state back. The integration stays ``Plant.advance`` (its RK4 sub-steps compiled in
hil/plant/_step.c), called from the loop. A frame the loop does not take (a brake frame, a bad or
out-of-range torque) goes back to the port's queue before the boundary, and ``Periodic.wait`` resumes the
same wait; a drive found silent hands the rest of its period to ``PlantProcess._finish``. The frames, the
state and the instants are the Python path's, bit for bit (tests/plant/test_plant_compiled_loop.py).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from hil import compiled, futex
from hil.bus import wire
from hil.bus.client import HilBus
from hil.bus.shm import NEVER, WAKES
from hil.loopstats import LoopStats, record_rows
from hil.plant.integrator import Plant
from hil.plant.link import MAX_MOTOR_TORQUE, TORQUE_ID_BASE

if TYPE_CHECKING:
    from hil.plant.process import PlantProcess

log = logging.getLogger(__name__)

#: hil/plant/_loop.c (None: not built, or HIL_PURE_PYTHON)
_loop = compiled.load("hil.plant._loop")


class CompiledPlantLoop:
    """Runs a :class:`~hil.plant.process.PlantProcess`'s periods in ``_loop.PlantLoop``."""

    def __init__(self, process: PlantProcess, port: Any, gseg: int) -> None:
        assert _loop is not None
        self.process = process
        self.port = port
        self.gseg = gseg
        plant = process.plant
        frames = process.shaft_frames()  # built once here: the loop packs the same frames' data
        self._frames = frames
        joints = tuple((joint, TORQUE_ID_BASE + axis, 1.0 / plant.ratio[joint])
                       for joint, axis in process.axis_of_joint.items())
        self.loop = c = _loop.PlantLoop(base=port.shared.base, index=port.index, tid=futex.thread_id(), never=NEVER,
                                        advance=plant.advance, q=plant.q, v=plant.v, tau=plant.tau_motor,
                                        joints=joints)
        c.wakes_flag = WAKES
        c.reject_flags = wire.EXTENDED | wire.REMOTE | wire.ERROR_FRAME
        c.gseg, c.max_torque, c.lost_after = gseg, MAX_MOTOR_TORQUE, process._lost_after
        self._done = (_loop.R_BATCH, _loop.R_UNTIL)
        self.periods = 0  # periods run in the loop
        self.handed = 0  # periods handed back to the Python path

    @classmethod
    def build(cls, process: PlantProcess) -> CompiledPlantLoop | None:
        """The compiled loop for ``process``, or None where only the Python path runs."""
        bus = process.bus
        if _loop is None or not isinstance(bus, HilBus) or process.timebase is not bus:
            return None
        port, gseg = bus.loop_port(), bus.segment_id(process.channel)
        if port is None or gseg is None:
            return None
        plant = process.plant
        if not (isinstance(plant, Plant) and isinstance(plant.q, list) and isinstance(plant.v, list)
                and isinstance(plant.tau_motor, list)) or len(process.axis_of_joint) > _loop.MAX_JOINTS:
            return None
        return cls(process, port, gseg)

    def obstacle(self) -> str | None:
        """Why the process is not in the state the loop runs (None: it is)."""
        p = self.process
        if p._periodic is None:
            return "not started"
        if p._braked or p._lost:
            return "a brake engaged, or a drive lost"
        return None

    def run(self, until: float | None, on_sample: Callable[[float, float], None] | None,
            loop: LoopStats | None = None) -> bool:
        """Periods in the loop; False when the next period is the Python path's to run. The periods go to
        ``loop`` (with the lateness each had when it ended, measured in the loop), else to ``on_sample``."""
        assert _loop is not None
        p, port, c = self.process, self.port, self.loop
        if self.obstacle() is not None:
            return False
        routes = [(self.gseg, msg.arbitration_id, False) for msg in self._frames]
        got = port.hand_to_loop(routes)
        if got is None:
            return False
        targets, generation = got
        for k, (msg, frame_targets) in enumerate(zip(self._frames, targets, strict=True)):
            c.route(k, frame_targets, msg.arbitration_id, wire.frame_flags(msg))
        self._to_loop(loop)
        try:
            reason = c.run(until, port._alive, generation)
        finally:
            self._from_loop(targets, generation)
        rows = c.rows()
        self.periods += record_rows(rows, loop, on_sample)
        if reason == _loop.R_TAIL:
            p._finish(c.tail_index, c.tail_before, c.tail_missed, c.tail_t0, on_sample)
            self.handed += 1
            return True
        if reason not in self._done:
            self.handed += 1
        return reason in self._done

    def _to_loop(self, loop: LoopStats | None) -> None:
        p, c = self.process, self.loop
        periodic = p._periodic
        assert periodic is not None
        c.held_ns = self.port.now_ns()
        c.origin, c.period = periodic.origin, periodic.period
        c.origin_ns, c.period_ns = periodic.origin_ns, periodic.period_ns
        c.index, c.missed, c.check_after = periodic.index, periodic.missed, p._check_after
        c.late_after = loop.late_after if loop is not None else p.period
        for k, joint in enumerate(p.axis_of_joint):
            c.joint(k, (p.plant.tau_motor[joint], p._heard.get(joint)))
        s = p.stats
        c.periods, c.overruns, c.torque_frames = s.periods, s.overruns, s.torque_frames
        c.compute_s, c.compute_max_s = s.compute_s, s.compute_max_s

    def _from_loop(self, targets: list[Any], generation: int) -> None:
        p, c, port = self.process, self.loop, self.port
        periodic = p._periodic
        assert periodic is not None
        port.resume(c.held_ns)
        outbox = [(frame_targets, self.gseg, msg.arbitration_id, wire.frame_flags(msg), len(data), data)
                  for msg, frame_targets, data in zip(self._frames, targets, c.take_outbox(), strict=False)]
        due, later = c.held()
        port.take_back(outbox, generation, due, later)
        periodic.index, periodic.missed, p._check_after = c.index, c.missed, c.check_after
        for k, joint in enumerate(p.axis_of_joint):
            _, heard = c.joint(k)
            if heard is not None:
                p._heard[joint] = heard
        s = p.stats
        s.periods, s.overruns, s.torque_frames = c.periods, c.overruns, c.torque_frames
        s.compute_s, s.compute_max_s = c.compute_s, c.compute_max_s


__all__ = ["CompiledPlantLoop"]
