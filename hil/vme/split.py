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
storage     + 125 µs  every module's record: the global-storage card's snapshot of the period
logger      + 130 µs  storage, io, observer and the cards' sensor structures (pwm, faults, bus, temperature)
=========== ========= ==================================================================================

All end before ``k P + T + q``, when the cards take the controller's words and write their next sensor
structures. Storage shares its instant with the amplifiers' ``k P + T`` (they touch no record), so the
chain of module instants, each a process woken in turn, is one shorter. The trajectory's time is the bus
time of the period less one period (the one-process cage's origin when the bus starts held at 0): a restarted
module goes on where the others are.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from enum import Enum
from operator import itemgetter, mul
from typing import Any

from hil.amplifier import CARD_SAMPLE_PERIOD
from hil.errors import MemoryFault
from hil.memory.addrmap import derive
from hil.memory.layout import VME_AXES, VME_MODULE
from hil.memory.records import RecordGroup, RecordWriter
from hil.uniq.params import BUS_VOLTAGE_LSB, TEMPERATURE_LSB
from hil.vme.cage import DualPort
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

_RECORD = derive(VME_MODULE)
MICRO: float = _RECORD.field("q0").meta.scale  # rad, rad/s, rad/s^2 per count of a module record's signals
MILLI: float = _RECORD.field("tau0").meta.scale  # N*m per count of its tau
_I32_MIN, _I32_MAX = -(1 << 31), (1 << 31) - 1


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
          ModuleKind.STORAGE: CARD_SAMPLE_PERIOD, ModuleKind.LOGGER: 1.04 * CARD_SAMPLE_PERIOD}


def _scale(name: str) -> float:
    return MILLI if name == "tau" else MICRO


def _picker(positions: Sequence[int]) -> Callable[[Sequence[Any]], tuple[Any, ...]]:
    """The items at ``positions`` of a snapshot, as a tuple (itemgetter gives one item bare)."""
    if len(positions) == 1:
        (only,) = positions
        return lambda snap: (snap[only],)
    return itemgetter(*positions)


Reader = Callable[[], "list[list[float]] | None"]
Publisher = Callable[[int, Sequence[float]], None]


class Records:
    """The VME region for the driven joints: read another module's per-axis signals, publish one module's.

    The per-period paths are built once per (module, names): a reader picks the fields out of one snapshot
    by position; a publisher sets the counts in the record's :class:`RecordWriter` (each module alone
    writes its record; the writer's values start from the record's, so the fields a module does not
    publish keep what they hold, as a read-modify-write keeps them) and stores it whole."""

    def __init__(self, mem: Any, joints: Sequence[int]) -> None:
        self.views = {kind: mem.view(f"vme{RECORD[kind]}") for kind in ModuleKind}
        self.joints = tuple(joints)
        self._writers: dict[ModuleKind, RecordWriter] = {}

    def _fields(self, names: Sequence[str]) -> list[str]:
        return [f"{name}{j}" for name in names for j in self.joints]

    def reader(self, kind: ModuleKind, *names: str, raw: bool = False) -> Callable[[], Any]:
        """A reader of ``kind``'s record: per name the driven joints' values (``raw``: the counts, in one
        flat tuple), or None while the module has never written (seq 0) or the record does not check."""
        view = self.views[kind]
        read = view.read
        index = view.spec.index  # (a field's place in the snapshot, seq first)
        pick = _picker([index[f] for f in self._fields(names)])
        n = len(self.joints)
        scales = tuple(_scale(name) for name in names for _ in self.joints)
        rows = tuple(slice(k * n, (k + 1) * n) for k in range(len(names)))

        def counts() -> tuple[int, ...] | None:
            try:
                snap = read()
            except MemoryFault:
                return None
            return None if snap[0] == 0 else pick(snap)

        def values() -> list[list[float]] | None:
            try:
                snap = read()
            except MemoryFault:
                return None
            if snap[0] == 0:
                return None
            # (map: C loops, no Python frame per read) the counts times their scales, then one list per name
            flat = list(map(mul, pick(snap), scales))
            return list(map(flat.__getitem__, rows))

        return counts if raw else values

    def group(self, *wanted: tuple[ModuleKind, tuple[str, ...]]) -> Callable[[], list[list[float]] | int]:
        """A reader of several modules' records in one copy (a :class:`RecordGroup`): per (kind, names), record
        after record, per name the driven joints' values; or, when a record does not check or was never
        written (seq 0), the index in ``wanted`` of the first such, each read alone as :meth:`reader` reads it
        (its retries and timeout), so a module counts and skips as it would reading them one by one."""
        group = RecordGroup([self.views[kind] for kind, _ in wanted])
        singles = [self.reader(kind, *names) for kind, names in wanted]
        fields: list[int] = []
        for at, (kind, names) in zip(group.offsets, wanted, strict=True):
            index = self.views[kind].spec.index
            fields += [at + index[f] for f in self._fields(names)]
        pick = _picker(fields)
        seqs = _picker(group.offsets)
        n = len(self.joints)
        scales = tuple(_scale(name) for _, names in wanted for name in names for _ in self.joints)
        rows = tuple(slice(k * n, (k + 1) * n) for k in range(len(scales) // n))
        read = group.read

        def one_by_one() -> list[list[float]] | int:
            out: list[list[float]] = []
            for i, single in enumerate(singles):
                got = single()
                if got is None:
                    return i
                out += got
            return out

        def values() -> list[list[float]] | int:
            try:
                flat = read()
            except MemoryFault:
                return one_by_one()
            if not all(seqs(flat)):
                return one_by_one()
            scaled = list(map(mul, pick(flat), scales))  # (as reader(): C loops, no Python frame)
            return list(map(scaled.__getitem__, rows))

        return values

    def read(self, kind: ModuleKind, *names: str) -> list[list[float]] | None:
        """Per name the driven joints' values, or None while the module has never written (seq 0)."""
        got: list[list[float]] | None = self.reader(kind, *names)()
        return got

    def writer(self, kind: ModuleKind, *names: str, raw: bool = False) -> Publisher:
        """``publish(runs, values)``: module ``kind``'s record with its run count and the driven joints'
        ``names`` (flat, name after name; ``raw``: already in counts), each as its scale's count (rounded,
        clamped to the i32), in one store."""
        rec = self._writers.get(kind)
        if rec is None:
            view = self.views[kind]
            rec = self._writers[kind] = RecordWriter(view)
            if view.written():
                rec.values[:] = view.read()[1:]  # (the snapshot without its seq: the writer's values)
            rec.values[rec.index["module"]] = RECORD[kind] + 1
        values, store, at_runs = rec.values, rec.store, rec.index["runs"]
        plan = tuple(zip((rec.index[f] for f in self._fields(names)),
                         (_scale(name) for name in names for _ in self.joints), strict=True))

        def publish(runs: int, signals: Sequence[float]) -> None:
            values[at_runs] = runs
            for (at, scale), v in zip(plan, signals, strict=True):
                c = round(v / scale)
                values[at] = c if _I32_MIN <= c <= _I32_MAX else (_I32_MIN if c < 0 else _I32_MAX)
            store()

        def publish_counts(runs: int, counts: Sequence[float]) -> None:
            values[at_runs] = runs
            for (at, _), c in zip(plan, counts, strict=True):
                values[at] = c
            store()

        return publish_counts if raw else publish


def _no_inputs() -> int:
    raise AssertionError("this support module reads no other module's record")


class ModuleCard:
    """One support module on its CPU card: ``tick`` reads its inputs, runs the module, publishes its record.

    ``tick`` is the kind's own step, chosen once; each reads only the records it needs through the readers
    built here (a record that does not check, or was never written, skips the period and counts in
    ``bad_records``)."""

    def __init__(self, kind: ModuleKind, mem: Any, axes: Sequence[int], cfg: ControllerConfig,
                 trajectory: Trajectory, model: ArmModel, period: float) -> None:
        self.kind = kind
        self.axes = tuple(axes)
        self.joints = tuple(a - 1 for a in self.axes)
        assert all(0 <= j < VME_AXES for j in self.joints)
        self.windows = [mem.card(j) for j in self.joints]
        self.sensor_reads = tuple(win.sensors.read for win in self.windows)
        self.records = R = Records(mem, self.joints)
        self.period = period
        self.offset = OFFSET[kind]
        n = len(self.axes)
        self.g = GlobalStorage(n)
        self.io = IoProgram(n, period)
        self.observer = Observer(model, period, self.joints)
        self.trajectory = trajectory
        self.controller = Controller(cfg, model, self.joints)
        self.logger = DataLogger()
        self.model = model
        self.mmi = Monitor(self.axes, cfg)
        self.seq = 0
        self.bad_records = 0
        self.mover: Mover | None = None
        self.tick: Callable[[float], None] = {
            ModuleKind.IO: self._io, ModuleKind.OBSERVER: self._observer, ModuleKind.TRAJECTORY: self._trajectory,
            ModuleKind.CONTROLLER: self._controller, ModuleKind.STORAGE: self._storage,
            ModuleKind.LOGGER: self._logger}[kind]
        self._publish = R.writer(kind, *{
            ModuleKind.IO: ("q", "w"), ModuleKind.OBSERVER: ("q", "w"), ModuleKind.TRAJECTORY: ("qd", "wd", "ad"),
            ModuleKind.CONTROLLER: ("q", "w", "qd", "wd", "ad", "tau"),
            ModuleKind.STORAGE: ("q", "w", "qd", "wd", "ad", "tau"), ModuleKind.LOGGER: ()}[kind],
            raw=kind == ModuleKind.STORAGE)
        # the records this kind reads, in one copy per period (the order: which failing one counts how)
        self._inputs: Callable[[], list[list[float]] | int] = _no_inputs
        if kind == ModuleKind.OBSERVER:
            self._inputs = R.group((ModuleKind.IO, ("q",)), (ModuleKind.CONTROLLER, ("tau",)))
        elif kind == ModuleKind.CONTROLLER:
            self._inputs = R.group((ModuleKind.IO, ("q", "w")), (ModuleKind.OBSERVER, ("w",)),
                                   (ModuleKind.TRAJECTORY, ("qd", "wd", "ad")))
        elif kind == ModuleKind.LOGGER:
            self._inputs = R.group((ModuleKind.IO, ("w",)), (ModuleKind.OBSERVER, ("w",)),
                                   (ModuleKind.STORAGE, ("q", "qd", "wd", "ad", "tau")))
        # the global-storage card copies the controller's counts: round(c * s / s) == c for every i32 count c
        # (the two roundings err by < 2^-21), so the copy is the float path's record to the bit
        self._controller_counts = R.reader(ModuleKind.CONTROLLER, "q", "w", "qd", "wd", "ad", "tau", raw=True)
        self.dualport: DualPort | None = None
        if kind == ModuleKind.TRAJECTORY:
            self.mover = Mover(mem, trajectory, period)
        if kind == ModuleKind.CONTROLLER:
            self.dualport = DualPort(self.windows)
            self.hold()

    def hold(self) -> None:
        """Before the first period (as the one-process cage): the words that hold the start pose, and the
        record the observer's first run reads them from."""
        assert self.dualport is not None
        self.desired(0.0)
        self.g.q = list(self.g.qd)
        self.dualport.command(self.controller.run(self.g))
        self.controller.seq = 0
        self.records.writer(ModuleKind.CONTROLLER, "tau")(0, self.g.tau)

    def desired(self, t: float, n: int | None = None) -> None:
        """The driven joints' (q, w, a) at trajectory time ``t`` (period ``n``: the mover's plan, if it has one)."""
        q, w, a = (self.trajectory.at(t) if self.mover is None or n is None
                   else self.mover.plan.at(self.mover.time(n, t)))
        g = self.g
        if self.joints == (0, 1, 2):  # (the trajectory's lists are its own, new at every step)
            g.qd, g.wd, g.ad = q, w, a
        else:
            g.qd = [q[j] for j in self.joints]
            g.wd = [w[j] for j in self.joints]
            g.ad = [a[j] for j in self.joints]

    def _time(self, instant: float) -> float:
        """The trajectory's time of the period of ``instant``: its bus time less one period."""
        return math.floor((instant - self.offset) / self.period + 0.5) * self.period - self.period

    def _sensors(self) -> list[Any] | None:
        try:
            return [read() for read in self.sensor_reads]
        except MemoryFault:  # a record that never checked: skip the period (keep the last values)
            self.bad_records += 1
            return None

    # ------------------------------------------------------------------ each kind's period
    def _io(self, instant: float) -> None:
        sensors = self._sensors()
        if sensors is None:
            return
        g = self.g
        self.io.run(g, sensors)
        self.seq = self.io.seq
        self._publish(self.seq, g.q + g.w_raw)

    def _observer(self, instant: float) -> None:
        got = self._inputs()
        if isinstance(got, int):
            self.bad_records += 1
            return
        g = self.g
        g.q, g.tau = got
        self.observer.run(g)
        self.seq = self.observer.seq
        self._publish(self.seq, g.q + g.w_observer)

    def _trajectory(self, instant: float) -> None:
        assert self.mover is not None
        g = self.g
        g.t = t = self._time(instant)
        n = round(t / self.period)
        self.mover.poll(n, t)
        self.desired(t, n)
        self.seq += 1
        self._publish(self.seq, g.qd + g.wd + g.ad)

    def _controller(self, instant: float) -> None:
        assert self.dualport is not None
        got = self._inputs()
        if isinstance(got, int):  # a record that never checked: skip the period, counted once
            self.bad_records += 1
            return
        g = self.g
        g.q, w_raw, g.w_observer, g.qd, g.wd, g.ad = got
        self._filter(w_raw)
        self.dualport.command(self.controller.run(g))
        self.seq = self.controller.seq
        self._publish(self.seq, g.q + g.w + g.qd + g.wd + g.ad + g.tau)

    def _storage(self, instant: float) -> None:
        counts = self._controller_counts()
        if counts is None:
            self.bad_records += 1
            return
        self.seq += 1
        self._publish(self.seq, counts)

    def _filter(self, w_raw: list[float]) -> None:
        """The I/O program's digital filter on the raw velocity it publishes (where it is used)."""
        g = self.g
        g.w_raw = w_raw
        alpha = self.io.alpha
        g.w_filtered = [f + alpha * (r - f) for f, r in zip(g.w_filtered, w_raw, strict=True)]

    def _logger(self, instant: float) -> None:
        g = self.g
        g.t = self._time(instant)
        sensors = self._sensors()
        got = self._inputs()
        if sensors is None:  # _sensors counted it
            return
        if isinstance(got, int):
            self.bad_records += 1
            return
        w_raw, g.w_observer, g.q, g.qd, g.wd, g.ad, g.tau = got
        self._filter(w_raw)
        if self.controller.with_feedforward:
            g.feedforward = self.controller.feedforward(g)
        pwm, faults, bus, temperature = g.pwm, g.faults, g.bus_voltage, g.temperature
        for i, s in enumerate(sensors):
            pwm[i], faults[i] = s.pwm, int(s.fault_status)
            bus[i], temperature[i] = s.bus_voltage * BUS_VOLTAGE_LSB, s.motor_temperature * TEMPERATURE_LSB
        self.logger.run(g)
        self.seq = self.logger.seq
        self._publish(self.seq, ())

    @property
    def monitor(self) -> dict[str, Any]:
        """The controller's card: what the host's MMI shows (as the one-process cage's; one dict, kept current)."""
        return self.mmi.update(self.g)
