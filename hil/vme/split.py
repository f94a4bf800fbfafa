"""The VME cage's support modules as processes of their own (``hil vme --module KIND``), one per CPU card,
exchanging through the global memory's VME region (``vme0``.. , :data:`hil.memory.layout.VME_MODULE`): each
writes only its own record and reads the others' and the cards' sensor structures (docs/uniq.md).

**The schedule** inside each 1 ms period ``k P`` (the cards sample at ``k P + q`` and read their dual-port
words at ``k P + T + q``, T = 125 µs, q the bus quantum of 10 µs): a module that reads another's output of
this period wakes after it, every instant in its own quantum, so in lock-step each reads the same data in
every run whatever the processes' start order:

=========== ========= ==================================================================================
module      instant   reads
=========== ========= ==================================================================================
io          + 62.5 µs the cards' sensor structures (of ``k P``)
observer    + 75 µs   io's q (this period), controller's tau (the last period's: the torque now acting)
trajectory  + 75 µs   the host's move request (hil.vme.mover; the bus time)
controller  + 87.5 µs io's q and raw w, observer's w, trajectory's qd, wd, ad; writes the dual-port RAMs
storage     + 100 µs  every module's record: the global-storage card's snapshot of the period
logger      + 112.5 µs storage, io, observer and the cards' sensor structures (pwm, faults, bus, temperature)
=========== ========= ==================================================================================

All end before ``k P + T + q``, when the cards take the controller's words. The trajectory's time is the bus
time of the period less one period (the one-process cage's origin when the bus starts held at 0): a restarted
module goes on where the others are.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import Enum
from typing import Any

from hil.amplifier import CARD_SAMPLE_PERIOD
from hil.errors import MemoryFault
from hil.memory import DriveMode
from hil.memory.addrmap import derive
from hil.memory.layout import VME_AXES, VME_MODULE
from hil.uniq.params import BUS_VOLTAGE_LSB, TEMPERATURE_LSB
from hil.vme.modules import ArmModel, Controller, ControllerConfig, DataLogger, GlobalStorage, IoProgram, Observer
from hil.vme.mover import Mover
from hil.vme.trajectory import Trajectory

_RECORD = derive(VME_MODULE)
MICRO: float = _RECORD.field("q0").meta.scale  # rad, rad/s, rad/s^2 per count of a module record's signals
MILLI: float = _RECORD.field("tau0").meta.scale  # N*m per count of its tau


class ModuleKind(Enum):
    IO = "io"
    OBSERVER = "observer"
    TRAJECTORY = "trajectory"
    CONTROLLER = "controller"
    STORAGE = "storage"
    LOGGER = "logger"


RECORD = {kind: i for i, kind in enumerate(ModuleKind)}  #: the record ``vme{i}`` each module writes
OFFSET = {ModuleKind.IO: CARD_SAMPLE_PERIOD / 2, ModuleKind.OBSERVER: 0.6 * CARD_SAMPLE_PERIOD,
          ModuleKind.TRAJECTORY: 0.6 * CARD_SAMPLE_PERIOD, ModuleKind.CONTROLLER: 0.7 * CARD_SAMPLE_PERIOD,
          ModuleKind.STORAGE: 0.8 * CARD_SAMPLE_PERIOD, ModuleKind.LOGGER: 0.9 * CARD_SAMPLE_PERIOD}


def _counts(value: float, scale: float) -> int:
    return max(-(1 << 31), min((1 << 31) - 1, round(value / scale)))


class Records:
    """The VME region for the driven joints: publish one module's per-axis signals, read another's."""

    def __init__(self, mem: Any, joints: Sequence[int]) -> None:
        self.views = {kind: mem.view(f"vme{RECORD[kind]}") for kind in ModuleKind}
        self.joints = tuple(joints)

    def publish(self, kind: ModuleKind, runs: int, **signals: Sequence[float]) -> None:
        words: dict[str, int] = {"module": RECORD[kind] + 1, "runs": runs}
        for name, values in signals.items():
            scale = MILLI if name == "tau" else MICRO
            for k, j in enumerate(self.joints):
                words[f"{name}{j}"] = _counts(values[k], scale)
        self.views[kind].write(**words)

    def read(self, kind: ModuleKind, *names: str) -> list[list[float]] | None:
        """Per name the driven joints' values, or None while the module has never written (seq 0)."""
        try:
            snap = self.views[kind].read()
        except MemoryFault:
            return None
        if snap.seq == 0:
            return None
        return [[getattr(snap, f"{name}{j}") * (MILLI if name == "tau" else MICRO) for j in self.joints]
                for name in names]


class ModuleCard:
    """One support module on its CPU card: ``tick`` reads its inputs, runs the module, publishes its record."""

    def __init__(self, kind: ModuleKind, mem: Any, axes: Sequence[int], cfg: ControllerConfig,
                 trajectory: Trajectory, model: ArmModel, period: float) -> None:
        self.kind = kind
        self.axes = tuple(axes)
        self.joints = tuple(a - 1 for a in self.axes)
        assert all(0 <= j < VME_AXES for j in self.joints)
        self.windows = [mem.card(j) for j in self.joints]
        self.records = Records(mem, self.joints)
        self.period = period
        self.offset = OFFSET[kind]
        n = len(self.axes)
        self.g = GlobalStorage(n)
        self.io = IoProgram(n, period)
        self.observer = Observer(model, period)
        self.trajectory = trajectory
        self.controller = Controller(cfg, model, self.joints)
        self.logger = DataLogger()
        self.model = model
        self.seq = 0
        self.bad_records = 0
        self.mover: Mover | None = None
        if kind == ModuleKind.TRAJECTORY:
            self.mover = Mover(mem, trajectory, period)
        if kind == ModuleKind.CONTROLLER:
            self.hold()

    def hold(self) -> None:
        """Before the first period (as the one-process cage): the words that hold the start pose, and the
        record the observer's first run reads them from."""
        self.desired(0.0)
        self.g.q = list(self.g.qd)
        self._command(self.controller.run(self.g))
        self.controller.seq = 0
        self.records.publish(ModuleKind.CONTROLLER, 0, tau=self.g.tau)

    def desired(self, t: float, n: int | None = None) -> None:
        """The driven joints' (q, w, a) at trajectory time ``t`` (period ``n``: the mover's plan, if it has one)."""
        q, w, a = (self.trajectory.at(t) if self.mover is None or n is None
                   else self.mover.plan.at(self.mover.time(n, t)))
        g = self.g
        g.qd = [q[j] for j in self.joints]
        g.wd = [w[j] for j in self.joints]
        g.ad = [a[j] for j in self.joints]

    def _command(self, words: Sequence[tuple[int, int, int]]) -> None:
        for win, (tau, mode, vel) in zip(self.windows, words, strict=True):
            win.dpram.write(torque_command=max(-32768, min(32767, tau)), drive_mode=DriveMode(mode),
                            velocity_command=max(-32768, min(32767, vel)))

    def _inputs(self, kind: ModuleKind, *names: str) -> bool:
        got = self.records.read(kind, *names)
        if got is None:
            self.bad_records += 1
            return False
        for name, values in zip(names, got, strict=True):
            setattr(self.g, name, values)
        return True

    def _sensors(self) -> list[Any] | None:
        try:
            return [win.sensors.read() for win in self.windows]
        except MemoryFault:  # a record that never checked: skip the period (keep the last values)
            self.bad_records += 1
            return None

    def tick(self, instant: float) -> None:
        g, kind, R = self.g, self.kind, self.records
        boundary = instant - self.offset
        g.t = math.floor(boundary / self.period + 0.5) * self.period - self.period
        if kind == ModuleKind.IO:
            sensors = self._sensors()
            if sensors is None:
                return
            self.io.run(g, sensors)
            self.seq = self.io.seq
            R.publish(kind, self.seq, q=g.q, w=g.w_raw)
        elif kind == ModuleKind.OBSERVER:
            if not (self._inputs(ModuleKind.IO, "q") and self._inputs(ModuleKind.CONTROLLER, "tau")):
                return
            self.observer.run(g, self.joints)
            self.seq = self.observer.seq
            R.publish(kind, self.seq, q=g.q, w=g.w_observer)
        elif kind == ModuleKind.TRAJECTORY:
            assert self.mover is not None
            n = round(g.t / self.period)
            self.mover.poll(n, g.t)
            self.desired(g.t, n)
            self.seq += 1
            R.publish(kind, self.seq, qd=g.qd, wd=g.wd, ad=g.ad)
        elif kind == ModuleKind.CONTROLLER:
            got = R.read(ModuleKind.IO, "q", "w")
            obs = R.read(ModuleKind.OBSERVER, "w")
            if got is None or obs is None or not self._inputs(ModuleKind.TRAJECTORY, "qd", "wd", "ad"):
                self.bad_records += 1
                return
            g.q, w_raw = got
            self._filter(w_raw)
            g.w_observer = obs[0]
            self._command(self.controller.run(g))
            self.seq = self.controller.seq
            R.publish(kind, self.seq, q=g.q, w=g.w, qd=g.qd, wd=g.wd, ad=g.ad, tau=g.tau)
        elif kind == ModuleKind.STORAGE:
            if not self._inputs(ModuleKind.CONTROLLER, "q", "w", "qd", "wd", "ad", "tau"):
                return
            self.seq += 1
            R.publish(kind, self.seq, q=g.q, w=g.w, qd=g.qd, wd=g.wd, ad=g.ad, tau=g.tau)
        else:
            self._log(g)

    def _filter(self, w_raw: Sequence[float]) -> None:
        """The I/O program's digital filter on the raw velocity it publishes (where it is used)."""
        g = self.g
        g.w_raw = list(w_raw)
        g.w_filtered = [f + self.io.alpha * (r - f) for f, r in zip(g.w_filtered, w_raw, strict=True)]

    def _log(self, g: GlobalStorage) -> None:
        sensors = self._sensors()
        io = self.records.read(ModuleKind.IO, "w")
        obs = self.records.read(ModuleKind.OBSERVER, "w")
        if sensors is None or io is None or obs is None or not self._inputs(
                ModuleKind.STORAGE, "q", "qd", "wd", "ad", "tau"):
            self.bad_records += 1
            return
        self._filter(io[0])
        g.w_observer = obs[0]
        cfg = self.controller.cfg
        if cfg.mode == DriveMode.CURRENT and cfg.feedforward:
            g.feedforward = self.controller.feedforward(g)
        for i, s in enumerate(sensors):
            g.pwm[i], g.faults[i] = s.pwm, int(s.fault_status)
            g.bus_voltage[i], g.temperature[i] = s.bus_voltage * BUS_VOLTAGE_LSB, s.motor_temperature * TEMPERATURE_LSB
        self.logger.run(g)
        self.seq = self.logger.seq
        self.records.publish(ModuleKind.LOGGER, self.seq)

    @property
    def monitor(self) -> dict[str, Any]:
        """The controller's card: what the host's MMI shows (as the one-process cage's)."""
        g, cfg = self.g, self.controller.cfg
        sets = [(cfg.high if high else cfg.low)[k] for k, high in enumerate(g.high_gains)]
        return {"axes": list(self.axes), "mode": DriveMode(cfg.mode).name.lower(), "desired": list(g.qd),
                "actual": list(g.q), "gain_set": ["high" if h else "low" for h in g.high_gains],
                "kp": [s.kp for s in sets], "kd": [s.kd for s in sets]}
