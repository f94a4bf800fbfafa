"""The VME cage's support modules (seed 002 §4.1-§4.2, §5.3), one class each, run every servo period by
:mod:`hil.vme.cage` in the data-flow order of the paper's Fig. 3: I/O program -> observer ->
trajectory generator -> controller -> data logger, all exchanging through :class:`GlobalStorage`.

Each module counts its runs in ``seq`` (shown by ``hil status``: a module whose ``seq`` stops is dead).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from operator import attrgetter
from pathlib import Path
from typing import Any

from hil.amplifier import GEAR_RATIO
from hil.memory import DriveMode
from hil.uniq.params import BUS_VOLTAGE_LSB, RESOLVER_LSB, TEMPERATURE_LSB, TORQUE_LSB, VELOCITY_LSB
from hil.vme.arm import ArmModel

TWO_PI = 2.0 * math.pi
WORDS = 1 << 16


class VelocitySource(Enum):
    RAW = "raw"  #: raw differentiation of the shaft angle
    FILTERED = "filtered"  #: the raw one through a first-order digital filter
    OBSERVER = "observer"  #: the observer's estimate (§4.1: the normal choice, reliable under current control)


@dataclass
class GlobalStorage:
    """The global-storage card: the latest value of every signal the modules exchange, per joint."""

    n: int
    seq: int = 0
    t: float = 0.0
    q: list[float] = field(default_factory=list)  # rad, I/O program
    w_raw: list[float] = field(default_factory=list)
    w_filtered: list[float] = field(default_factory=list)
    w_observer: list[float] = field(default_factory=list)
    w: list[float] = field(default_factory=list)  # rad/s: the one the controller uses
    qd: list[float] = field(default_factory=list)  # trajectory generator
    wd: list[float] = field(default_factory=list)
    ad: list[float] = field(default_factory=list)
    tau: list[float] = field(default_factory=list)  # N*m, controller (as written to the dual-port RAM)
    feedforward: list[float] = field(default_factory=list)
    high_gains: list[bool] = field(default_factory=list)
    pwm: list[int] = field(default_factory=list)  # monitored (the cards' sensor structures)
    faults: list[int] = field(default_factory=list)
    bus_voltage: list[float] = field(default_factory=list)
    temperature: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        for name in ("q", "w_raw", "w_filtered", "w_observer", "w", "qd", "wd", "ad", "tau", "feedforward",
                     "bus_voltage", "temperature"):
            setattr(self, name, [0.0] * self.n)
        self.high_gains = [False] * self.n
        self.pwm = [0] * self.n
        self.faults = [0] * self.n


class IoProgram:
    """Shaft angles from the motor resolver and a revolution count (started from the coarse and fine output
    resolvers), velocity three ways (§4.1)."""

    def __init__(self, n: int, period: float, filter_hz: float = 50.0) -> None:
        self.n = n
        self.period = period
        self.alpha = 1.0 - math.exp(-TWO_PI * filter_hz * period)
        self.revs = [0] * n
        self.last_word: list[int | None] = [None] * n
        self.seq = 0

    def start_angle(self, coarse: int, fine: int) -> float:
        """The joint angle of the output resolvers, in (-pi, pi]."""
        q = (coarse + fine / WORDS) * RESOLVER_LSB
        return q - TWO_PI if q > math.pi else q

    def run(self, g: GlobalStorage, sensors: Sequence[Any]) -> None:
        self.seq += 1
        for i, s in enumerate(sensors):
            word = s.motor_resolver
            last = self.last_word[i]
            if last is None:  # the revolution count the output resolvers give
                q0 = self.start_angle(s.coarse_resolver, s.fine_resolver)
                self.revs[i] = round((q0 * GEAR_RATIO - word * RESOLVER_LSB) / TWO_PI)
            else:
                step = word - last
                if step > WORDS // 2:
                    self.revs[i] -= 1
                elif step < -WORDS // 2:
                    self.revs[i] += 1
            self.last_word[i] = word
            q = (self.revs[i] * TWO_PI + word * RESOLVER_LSB) / GEAR_RATIO
            raw = 0.0 if last is None else (q - g.q[i]) / self.period
            g.w_raw[i] = raw
            g.w_filtered[i] += self.alpha * (raw - g.w_filtered[i])
            g.q[i] = q
            g.pwm[i] = s.pwm
            g.faults[i] = int(s.fault_status)
            g.bus_voltage[i] = s.bus_voltage * BUS_VOLTAGE_LSB
            g.temperature[i] = s.motor_temperature * TEMPERATURE_LSB


class Observer:
    """Velocity from the commanded torques and the dynamic model (§4.1): q^' = w^ + l1 e,
    w^' = a(q, w^, tau_cmd) + l2 e with e = q - q^, poles at ``bandwidth`` (a double pole). ``joints``: the
    driven ones (0-based), in the order of the storage's per-axis lists."""

    def __init__(self, model: ArmModel, period: float, joints: Sequence[int], bandwidth: float = 60.0) -> None:
        self.model = model
        self.period = period
        self.joints = tuple(joints)
        self.driven = tuple(j in self.joints for j in range(3))
        self.free = tuple(j for j in range(3) if j not in self.joints)  # held by their brakes
        wb = TWO_PI * bandwidth
        self.l1, self.l2 = 2 * wb, wb * wb
        self.q: list[float] | None = None
        self.w = [0.0, 0.0, 0.0]
        self.seq = 0

    def run(self, g: GlobalStorage) -> None:
        self.seq += 1
        q_full = list(self.model.rest)
        tau = [0.0, 0.0, 0.0]
        gq, gtau = g.q, g.tau
        for k, j in enumerate(self.joints):
            q_full[j] = gq[k]
            tau[j] = gtau[k]
        if self.q is None:
            self.q = list(q_full)
        if self.free:  # joints the cage does not drive are held by their brakes: their torque balances the model
            held = self.model.inverse(q_full, [0.0] * 3, [0.0] * 3)
            for j in self.free:
                tau[j] = held[j]
        q, w = self.q, self.w
        acc = self.model.acceleration(q, w, tau)
        h, l1, l2 = self.period, self.l1, self.l2
        for j, driven in enumerate(self.driven):
            e = q_full[j] - q[j]
            q[j] += h * (w[j] + l1 * e)
            w[j] += h * ((acc[j] if driven else 0.0) + l2 * e)
        w_obs = g.w_observer
        for k, j in enumerate(self.joints):
            w_obs[k] = w[j]


@dataclass(frozen=True)
class Gains:
    kp: float  # N*m/rad
    kd: float = 0.0  # N*m s/rad


@dataclass(frozen=True)
class ControllerConfig:
    mode: DriveMode
    high: Sequence[Gains]  # per joint, while |w_des| > tolerance
    low: Sequence[Gains]  # per joint, below it
    tolerance: float = 0.1  # rad/s
    feedforward: bool = True  # dynamics, gravity and friction (current control only: §5.3)
    velocity: VelocitySource = VelocitySource.OBSERVER
    tau_limit: float = 400.0  # N*m: the cards' motor limit at the joint


class Controller:
    """Eq. 1 with Ki = 0 (current control, §5.3: the integral caused oscillations, §7.2) with two gain sets
    switched on the desired velocity's tolerance and the model's feedforward; eq. 2 (Kp only, §5.3) in
    voltage control, with the desired velocity as the dual-port velocity command."""

    def __init__(self, cfg: ControllerConfig, model: ArmModel, joints: Sequence[int]) -> None:
        self.cfg = cfg
        self.model = model
        self.joints = tuple(joints)
        self.seq = 0
        # what the configuration decides once, not every period
        self.source = {VelocitySource.RAW: "w_raw", VelocitySource.FILTERED: "w_filtered",
                       VelocitySource.OBSERVER: "w_observer"}[cfg.velocity]  #: the storage's list it uses
        self.current = cfg.mode == DriveMode.CURRENT
        self.voltage = cfg.mode == DriveMode.VOLTAGE
        self.with_feedforward = self.current and cfg.feedforward
        self.sets = tuple((cfg.low[k], cfg.high[k]) for k in range(len(self.joints)))  #: [high] per joint

    def feedforward(self, g: GlobalStorage) -> list[float]:
        """The model's torques (dynamics, gravity, friction) along the desired motion, per driven joint."""
        qd, wd, ad = list(self.model.rest), [0.0] * 3, [0.0] * 3
        gqd, gwd, gad = g.qd, g.wd, g.ad
        for k, j in enumerate(self.joints):
            qd[j], wd[j], ad[j] = gqd[k], gwd[k], gad[k]
        full = self.model.inverse(qd, wd, ad)
        return [full[j] for j in self.joints]

    def run(self, g: GlobalStorage) -> list[tuple[int, int, int]]:
        """The dual-port words (torque, drive mode, velocity command) per joint."""
        self.seq += 1
        cfg = self.cfg
        g.w = w = list(getattr(g, self.source))
        ff = self.feedforward(g) if self.with_feedforward else [0.0] * len(self.joints)
        current, voltage, mode = self.current, self.voltage, int(cfg.mode)
        tolerance, limit = cfg.tolerance, cfg.tau_limit
        qd, q, wd = g.qd, g.q, g.wd
        words = []
        for k, sets in enumerate(self.sets):
            high = abs(wd[k]) > tolerance
            gains = sets[high]
            e = qd[k] - q[k]
            tau = gains.kp * e + gains.kd * (wd[k] - w[k]) + ff[k] if current else gains.kp * e
            # max(-limit, min(limit, tau)) as compares: min keeps tau only below the limit (a NaN gives the limit)
            tau = tau if tau < limit else limit
            tau = tau if tau > -limit else -limit
            g.tau[k] = tau
            g.feedforward[k] = ff[k]
            g.high_gains[k] = high
            words.append((round(tau / TORQUE_LSB), mode, round(wd[k] / VELOCITY_LSB) if voltage else 0))
        return words


class Monitor:
    """What the host's MMI shows of the cage (seed 002 §4.3): per driven axis the desired and actual position,
    the gain set in use and its gains. :meth:`update` brings one dict up to date in place every period (the
    loop figures publish it; the gain lists change only when a gain set switches)."""

    def __init__(self, axes: Sequence[int], cfg: ControllerConfig) -> None:
        self.cfg = cfg
        self.figures: dict[str, Any] = {"axes": list(axes), "mode": DriveMode(cfg.mode).name.lower(), "desired": [],
                                        "actual": [], "gain_set": [], "kp": [], "kd": []}
        self._shown: list[bool] | None = None  # the gain sets the lists show

    def update(self, g: GlobalStorage) -> dict[str, Any]:
        f, cfg = self.figures, self.cfg
        f["desired"][:] = g.qd
        f["actual"][:] = g.q
        if g.high_gains != self._shown:
            self._shown = list(g.high_gains)
            sets = [(cfg.high if high else cfg.low)[k] for k, high in enumerate(g.high_gains)]
            f["gain_set"][:] = ["high" if h else "low" for h in g.high_gains]
            f["kp"][:] = [s.kp for s in sets]
            f["kd"][:] = [s.kd for s in sets]
        return f


class DataLogger:
    """Samples the control variables every period and writes them to a MATLAB file (§4.2). Each signal's
    rows go to one growing array of doubles (appended in place, a C loop per signal and period)."""

    SIGNALS = ("q", "qd", "wd", "w_raw", "w_filtered", "w_observer", "tau", "feedforward", "pwm", "faults",
               "bus_voltage", "temperature")

    def __init__(self) -> None:
        self.t = array("d")
        self.rows: dict[str, array[float]] = {name: array("d") for name in self.SIGNALS}
        self._signals = attrgetter(*self.SIGNALS)  # the storage's lists, in SIGNALS order
        self._columns = tuple(self.rows.values())
        self.seq = 0

    def run(self, g: GlobalStorage) -> None:
        self.seq += 1
        self.t.append(g.t)
        for column, values in zip(self._columns, self._signals(g), strict=True):
            column.extend(values)  # (ints as float() makes them: pwm, faults)

    def save(self, path: Path, meta: dict[str, Any]) -> None:
        import numpy as np
        from scipy.io import savemat

        samples = len(self.t)
        data: dict[str, Any] = {"t": np.array(self.t, dtype=np.float64)}
        for name, column in self.rows.items():  # one row of the driven joints per sample (none: an empty array)
            data[name] = np.array(column, dtype=np.float64).reshape(samples, -1) if samples else np.asarray([])
        data.update({k: v for k, v in meta.items()})
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            savemat(f, data)
        tmp.replace(path)
