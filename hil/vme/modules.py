"""The VME cage's support modules (seed 002 §4.1-§4.2, §5.3), one class each, run every servo period by
:mod:`hil.vme.cage` in the data-flow order of the paper's Fig. 3: I/O program -> observer ->
trajectory generator -> controller -> data logger, all exchanging through :class:`GlobalStorage`.

Each module counts its runs in ``seq`` (shown by ``hil status``: a module whose ``seq`` stops is dead).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from hil.amplifier import GEAR_RATIO
from hil.memory import DriveMode
from hil.plant.model import solve
from hil.plant.uniq import UNIQ_AXES, Uniq
from hil.uniq.params import BUS_VOLTAGE_LSB, RESOLVER_LSB, TEMPERATURE_LSB, TORQUE_LSB, VELOCITY_LSB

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


class ArmModel:
    """The arm's dynamics for the support modules: hil.plant.uniq's model (read, not changed) with the
    harmonic drives' friction; ``payload`` as the plant's."""

    def __init__(self, payload: float, rest: Sequence[float]) -> None:
        self.model = Uniq(payload=payload, rotor_inertia=[a.rotor_inertia for a in UNIQ_AXES])
        self.axes = UNIQ_AXES
        self.rest = list(rest)  #: rad: where the joints the cage does not drive stand (the plant's start)

    def friction(self, w: Sequence[float]) -> list[float]:
        return [a.viscous * v + a.coulomb * math.tanh(v / a.coulomb_velocity) for a, v in zip(self.axes, w,
                                                                                              strict=True)]

    def inverse(self, q: Sequence[float], w: Sequence[float], a: Sequence[float]) -> list[float]:
        """Joint torques for (q, w, a): M(q) a + b(q, w) + friction(w)."""
        m = self.model.mass_matrix(q)
        b = self.model.bias(q, w)
        f = self.friction(w)
        return [sum(m[i][j] * a[j] for j in range(3)) + b[i] + f[i] for i in range(3)]

    def acceleration(self, q: Sequence[float], w: Sequence[float], tau: Sequence[float]) -> list[float]:
        b = self.model.bias(q, w)
        f = self.friction(w)
        return solve(self.model.mass_matrix(q), [t - bi - fi for t, bi, fi in zip(tau, b, f, strict=True)])


class Observer:
    """Velocity from the commanded torques and the dynamic model (§4.1): q^' = w^ + l1 e,
    w^' = a(q, w^, tau_cmd) + l2 e with e = q - q^, poles at ``bandwidth`` (a double pole)."""

    def __init__(self, model: ArmModel, period: float, bandwidth: float = 60.0) -> None:
        self.model = model
        self.period = period
        wb = TWO_PI * bandwidth
        self.l1, self.l2 = 2 * wb, wb * wb
        self.q: list[float] | None = None
        self.w = [0.0, 0.0, 0.0]
        self.seq = 0

    def run(self, g: GlobalStorage, joints: Sequence[int]) -> None:
        self.seq += 1
        q_full = list(self.model.rest)
        for k, j in enumerate(joints):
            q_full[j] = g.q[k]
        if self.q is None:
            self.q = list(q_full)
        tau = [0.0, 0.0, 0.0]
        for k, j in enumerate(joints):
            tau[j] = g.tau[k]
        # joints the cage does not drive are held by their brakes here: their torque balances the model
        held = self.model.inverse(q_full, [0.0] * 3, [0.0] * 3)
        for j in range(3):
            if j not in joints:
                tau[j] = held[j]
        acc = self.model.acceleration(self.q, self.w, tau)
        h = self.period
        for j in range(3):
            e = q_full[j] - self.q[j]
            self.q[j] += h * (self.w[j] + self.l1 * e)
            self.w[j] += h * ((acc[j] if j in joints else 0.0) + self.l2 * e)
        for k, j in enumerate(joints):
            g.w_observer[k] = self.w[j]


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

    def feedforward(self, g: GlobalStorage) -> list[float]:
        """The model's torques (dynamics, gravity, friction) along the desired motion, per driven joint."""
        qd, wd, ad = list(self.model.rest), [0.0] * 3, [0.0] * 3
        for k, j in enumerate(self.joints):
            qd[j], wd[j], ad[j] = g.qd[k], g.wd[k], g.ad[k]
        full = self.model.inverse(qd, wd, ad)
        return [full[j] for j in self.joints]

    def run(self, g: GlobalStorage) -> list[tuple[int, int, int]]:
        """The dual-port words (torque, drive mode, velocity command) per joint."""
        self.seq += 1
        cfg = self.cfg
        src = {VelocitySource.RAW: g.w_raw, VelocitySource.FILTERED: g.w_filtered,
               VelocitySource.OBSERVER: g.w_observer}[cfg.velocity]
        g.w = list(src)
        ff = self.feedforward(g) if cfg.mode == DriveMode.CURRENT and cfg.feedforward else [0.0] * len(self.joints)
        words = []
        for k in range(len(self.joints)):
            high = abs(g.wd[k]) > cfg.tolerance
            gains = (cfg.high if high else cfg.low)[k]
            e = g.qd[k] - g.q[k]
            if cfg.mode == DriveMode.CURRENT:
                tau = gains.kp * e + gains.kd * (g.wd[k] - g.w[k]) + ff[k]
            else:
                tau = gains.kp * e
            tau = max(-cfg.tau_limit, min(cfg.tau_limit, tau))
            g.tau[k] = tau
            g.feedforward[k] = ff[k]
            g.high_gains[k] = high
            words.append((round(tau / TORQUE_LSB), int(cfg.mode), round(g.wd[k] / VELOCITY_LSB)
                          if cfg.mode == DriveMode.VOLTAGE else 0))
        return words


class DataLogger:
    """Samples the control variables every period and writes them to a MATLAB file (§4.2)."""

    SIGNALS = ("q", "qd", "wd", "w_raw", "w_filtered", "w_observer", "tau", "feedforward", "pwm", "faults",
               "bus_voltage", "temperature")

    def __init__(self) -> None:
        self.t: list[float] = []
        self.rows: dict[str, list[list[float]]] = {name: [] for name in self.SIGNALS}
        self.seq = 0

    def run(self, g: GlobalStorage) -> None:
        self.seq += 1
        self.t.append(g.t)
        for name in self.SIGNALS:
            self.rows[name].append([float(v) for v in getattr(g, name)])

    def save(self, path: Path, meta: dict[str, Any]) -> None:
        import numpy as np
        from scipy.io import savemat

        data: dict[str, Any] = {"t": np.asarray(self.t)}
        for name, rows in self.rows.items():
            data[name] = np.asarray(rows)
        data.update({k: v for k, v in meta.items()})
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            savemat(f, data)
        tmp.replace(path)
