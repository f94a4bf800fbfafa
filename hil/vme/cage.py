"""One CPU card of the VME cage running the support modules (``hil vme``), between the UNIQ cards' memory
structures in the global memory (the cage's address space) and their dual-port RAMs.

**The servo period** is 1 ms, the plant's period and the rate the paper's host-side loop ran at (§4: the
modules compute torques for the cards' 8 kHz loops; eq. 1 and 2 act on positions that the 1:100 drives
and the arm's inertia change far slower than 1 kHz). **Its instant** is ``k P + T/2`` (T the cards'
125 µs): the cards sample at ``k P + q`` (q the bus's delivery quantum) and write their sensor structures
then; half a card period later nothing writes, so the modules read the sample of ``k P`` and the cards
read the new dual-port words at ``k P + T + q``, in every run alike: a lock-step run stays bit-identical
(the cage wakes on its own timer, no frame wakes it).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hil.amplifier import CARD_SAMPLE_PERIOD
from hil.bus.timebase import Periodic, Timebase, timebase_for
from hil.errors import MemoryFault
from hil.memory import DriveMode
from hil.vme.modules import ArmModel, Controller, ControllerConfig, DataLogger, GlobalStorage, IoProgram, Observer
from hil.vme.trajectory import Trajectory

log = logging.getLogger("hil.vme")

SERVO_PERIOD = 1e-3  # s


@dataclass
class CageStats:
    ticks: int = 0
    missed: int = 0
    bad_records: int = 0  # a sensor structure whose checksum or seq did not hold when read
    compute_s: float = 0.0

    def summary(self) -> str:
        return f"ticks={self.ticks} missed={self.missed} bad_records={self.bad_records} compute_s={self.compute_s:.6g}"


class Cage:
    """The support modules for the cards of ``axes`` (1-based: card window ``axis - 1``)."""

    def __init__(self, bus: can.BusABC, mem: Any, axes: Sequence[int], cfg: ControllerConfig,
                 trajectory: Trajectory, model: ArmModel, *, period: float = SERVO_PERIOD,
                 timebase: Timebase | None = None) -> None:
        self.axes = tuple(axes)
        self.joints = tuple(a - 1 for a in self.axes)
        self.windows = [mem.card(j) for j in self.joints]
        self.period = period
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self.storage = GlobalStorage(len(self.axes))
        self.io = IoProgram(len(self.axes), period)
        self.observer = Observer(model, period)
        self.trajectory = trajectory
        self.controller = Controller(cfg, model, self.joints)
        self.logger = DataLogger()
        self.model = model
        self.stats = CageStats()
        self._stop = threading.Event()
        self._t0: float | None = None
        self.trajectory_seq = 0
        set_wake = getattr(bus, "set_wake_filters", None)
        if set_wake is not None:
            set_wake([])
        self.hold()

    def hold(self) -> None:
        """Before the first period: the dual-port words that hold the start pose (the model's gravity
        torque under current control; eq. 2 gives none at zero error)."""
        g = self.storage
        self.desired(0.0)
        g.q = list(g.qd)
        words = self.controller.run(g)
        self.controller.seq = 0
        self.trajectory_seq = 0
        for win, (tau, mode, vel) in zip(self.windows, words, strict=True):
            win.dpram.write(torque_command=tau, drive_mode=DriveMode(mode), velocity_command=vel)

    def desired(self, t: float) -> None:
        """The trajectory generator's step: the driven joints' (q, w, a) at ``t``."""
        q, w, a = self.trajectory.at(t)
        g = self.storage
        g.qd = [q[j] for j in self.joints]
        g.wd = [w[j] for j in self.joints]
        g.ad = [a[j] for j in self.joints]
        self.trajectory_seq += 1

    def stop(self) -> None:
        self._stop.set()

    @property
    def module_seqs(self) -> dict[str, int]:
        return {"io": self.io.seq, "observer": self.observer.seq, "trajectory": self.trajectory_seq,
                "controller": self.controller.seq, "logger": self.logger.seq, "storage": self.storage.seq}

    @property
    def monitor(self) -> dict[str, Any]:
        """What the host's MMI shows of the cage (seed 002 §4.3): per driven axis the desired and actual
        position, the gain set in use and its gains (bus voltage and motor temperature: the cards' table)."""
        g, cfg = self.storage, self.controller.cfg
        sets = [(cfg.high if high else cfg.low)[k] for k, high in enumerate(g.high_gains)]
        return {"axes": list(self.axes), "mode": DriveMode(cfg.mode).name.lower(), "desired": list(g.qd),
                "actual": list(g.q), "gain_set": ["high" if h else "low" for h in g.high_gains],
                "kp": [s.kp for s in sets], "kd": [s.kd for s in sets]}

    def tick(self, instant: float) -> None:
        g = self.storage
        if self._t0 is None:
            self._t0 = instant
        g.t = instant - self._t0
        sensors = []
        for win in self.windows:
            try:
                sensors.append(win.sensors.read())
            except MemoryFault:  # a record that never checked: keep last period's values
                self.stats.bad_records += 1
                return
        self.io.run(g, sensors)
        self.observer.run(g, self.joints)
        self.desired(g.t)
        g.seq += 1
        words = self.controller.run(g)
        for win, (tau, mode, vel) in zip(self.windows, words, strict=True):
            win.dpram.write(torque_command=max(-32768, min(32767, tau)), drive_mode=DriveMode(mode),
                            velocity_command=max(-32768, min(32767, vel)))
        self.logger.run(g)

    def run(self, until: float | None = None, on_tick: Callable[[float, float], None] | None = None) -> CageStats:
        return serve(self.timebase, self.period, CARD_SAMPLE_PERIOD / 2, self.tick, self._stop, self.stats,
                     until, on_tick)

    def save(self, path: Path, meta: dict[str, Any]) -> None:
        self.logger.save(path, {"axes": list(self.axes), **meta})


def serve(tb: Timebase, period: float, offset: float, tick: Callable[[float], None], stop: threading.Event,
          stats: CageStats, until: float | None = None,
          on_tick: Callable[[float, float], None] | None = None) -> CageStats:
    """Run ``tick(instant)`` at every ``k period + offset`` of the bus clock from the next one on (the
    one-process cage, and each support module's card of :mod:`hil.vme.split` at its own offset)."""
    now = tb.now()
    first = (math.floor(now / period + 1e-9) + 1) * period + offset
    grid = Periodic(tb, period, start=first - period)
    while not stop.is_set():
        grid.wait()
        instant = grid.deadline(grid.index)
        if until is not None and instant > until:
            break
        t0 = time.perf_counter()
        tick(instant)
        spent = time.perf_counter() - t0
        stats.ticks += 1
        stats.compute_s += spent
        if on_tick is not None:
            on_tick(instant, spent)
    stats.missed = grid.missed
    return stats
