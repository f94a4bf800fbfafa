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
from hil.memory.records import RecordWriter
from hil.vme.modules import (
    ArmModel,
    Controller,
    ControllerConfig,
    DataLogger,
    GlobalStorage,
    IoProgram,
    Monitor,
    Observer,
)
from hil.vme.mover import Mover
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


class DualPort:
    """The driven cards' dual-port RAMs, which the controller alone writes: one :class:`RecordWriter` each,
    its values starting from the record's (the reserved word kept as a read-modify-write keeps it), the
    torque, drive mode and velocity command stored whole at every command (the words the checked write
    stores: the mode as its raw value, the commands clamped to their i16)."""

    def __init__(self, windows: Sequence[Any]) -> None:
        self.ports: list[tuple[list[Any], Callable[[], None]]] = []
        for win in windows:
            view = win.dpram
            writer = RecordWriter(view)
            if view.written():
                writer.values[:] = view.read()[1:]  # (the snapshot without its seq: the writer's values)
            self.ports.append((writer.values, writer.store))
            ix = writer.index
            self._at = ix["torque_command"], ix["drive_mode"], ix["velocity_command"]

    def command(self, words: Sequence[tuple[int, int, int]]) -> None:
        """Per card (torque, drive mode, velocity command) in counts."""
        at_tau, at_mode, at_vel = self._at
        for (values, store), (tau, mode, vel) in zip(self.ports, words, strict=True):
            values[at_tau] = tau if -32768 <= tau <= 32767 else (-32768 if tau < 0 else 32767)
            values[at_mode] = mode  # (Controller.run's int(cfg.mode): a DriveMode's raw value)
            values[at_vel] = vel if -32768 <= vel <= 32767 else (-32768 if vel < 0 else 32767)
            store()


class Cage:
    """The support modules for the cards of ``axes`` (1-based: card window ``axis - 1``)."""

    def __init__(self, bus: can.BusABC, mem: Any, axes: Sequence[int], cfg: ControllerConfig,
                 trajectory: Trajectory, model: ArmModel, *, period: float = SERVO_PERIOD,
                 timebase: Timebase | None = None) -> None:
        self.axes = tuple(axes)
        self.joints = tuple(a - 1 for a in self.axes)
        self.windows = [mem.card(j) for j in self.joints]
        self.sensor_reads = tuple(win.sensors.read for win in self.windows)
        self.dualport = DualPort(self.windows)
        self.period = period
        self.timebase = timebase if timebase is not None else timebase_for(bus)
        self.storage = GlobalStorage(len(self.axes))
        self.io = IoProgram(len(self.axes), period)
        self.observer = Observer(model, period, self.joints)
        self.trajectory = trajectory
        self.mover = Mover(mem, trajectory, period)  # the host's move requests, as the split cage's module takes them
        self.controller = Controller(cfg, model, self.joints)
        self.logger = DataLogger()
        self.model = model
        self.mmi = Monitor(self.axes, cfg)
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
        self.dualport.command(self.controller.run(g))
        self.controller.seq = 0
        self.trajectory_seq = 0

    def desired(self, t: float, n: int | None = None) -> None:
        """The trajectory generator's step: the driven joints' (q, w, a) at ``t`` (period ``n``: the
        mover's plan, the path until a move is requested)."""
        q, w, a = self.trajectory.at(t) if n is None else self.mover.plan.at(self.mover.time(n, t))
        g = self.storage
        if self.joints == (0, 1, 2):  # (the trajectory's lists are its own, new at every step)
            g.qd, g.wd, g.ad = q, w, a
        else:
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
        return self.mmi.update(self.storage)  # (one dict, kept current in place)

    def tick(self, instant: float) -> None:
        g = self.storage
        if self._t0 is None:
            self._t0 = instant
        g.t = instant - self._t0
        try:
            sensors = [read() for read in self.sensor_reads]
        except MemoryFault:  # a record that never checked: keep last period's values
            self.stats.bad_records += 1
            return
        self.io.run(g, sensors)
        self.observer.run(g)
        n = round(g.t / self.period)
        self.mover.poll(n, g.t)
        self.desired(g.t, n)
        g.seq += 1
        self.dualport.command(self.controller.run(g))
        self.logger.run(g)

    def run(self, until: float | None = None, on_tick: Callable[[float, float], None] | None = None) -> CageStats:
        return serve(self.timebase, self.period, CARD_SAMPLE_PERIOD / 2, self.tick, self._stop, self.stats,
                     until, on_tick)

    def save(self, path: Path, meta: dict[str, Any]) -> None:
        self.logger.save(path, {"axes": list(self.axes), **meta})


def serve(tb: Timebase, period: float, offset: float, tick: Callable[[float], None], stop: threading.Event | None,
          stats: CageStats, until: float | None = None,
          on_tick: Callable[[float, float], None] | None = None) -> CageStats:
    """Run ``tick(instant)`` at every ``k period + offset`` of the bus clock from the next one on (the
    one-process cage, and each support module's card of :mod:`hil.vme.split` at its own offset)."""
    now = tb.now()
    first = (math.floor(now / period + 1e-9) + 1) * period + offset
    grid = Periodic(tb, period, start=first - period)
    stopped = stop.is_set if stop is not None else None  # (None: until ``until`` or a signal, no check per period)
    while stopped is None or not stopped():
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
