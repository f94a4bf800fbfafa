"""The parameters a campaign can fix, sweep or sample, and what each does to a run (docs/campaigns.md).

    check_value("payload", 5)                  # -> 5.0 (ConfigError if the value is not one it takes)
    system, experiment = configure(load_system("scara"), {"payload": 5.0, "controller": "adaptive"})

:func:`configure` turns a run's parameters into the system it starts (payload, plant friction) and
the experiment it runs there (controller and firmware of each axis, trajectory, faults). It runs in
the run's own process.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from firmware_models.adaptive import ALL_ESTIMATES, AdaptiveComputedTorqueModel, converging_gains, parameter_gram
from hil.campaign.trajectory import multisine
from hil.errors import ConfigError
from hil.host.experiment import ADAPTIVE_GAINS
from hil.host.scales import volts_per_joint_torque
from hil.host.system import System
from hil.plant import registry
from hil.plant.scara import SCARA_AXES

CONTROLLERS = ("pid", "adaptive")
TRAJECTORIES = ("step", "pe")
READY_TIMEOUT = 180.0  # wall s for a run's nodes to join and report ready (the system file's, if longer)
DEFAULT_DURATION = {"step": 2.0, "pe": 20.0}  # s: the §5 step's record; long enough for the estimates
FRICTION_READINGS = ("joint", "motor")  # Table 2 read at the joint (as the plant applies it) or at the motor
ADAPTATIONS = ("example", "converging")
CONVERGING_Q = 1000.0  # Q = q I: P, and so the update, scale with q (its declared maximum)
CONVERGING_TIME_CONSTANT = 1.0  # s: each estimate alone, along the multisine (converging_gains)
FAULT_KINDS = ("drop", "delay", "error")  # hil.bus.faults.FaultAction's values
ADAPTIVE_JOINTS = (1, 2)
FIRMWARE_KEY = re.compile(r"^firmware\.(\d)\.([A-Za-z_][A-Za-z0-9_]*)$")
ADAPTIVE_KEY = re.compile(r"^adaptive\.([A-Za-z_][A-Za-z0-9_]*)$")


@dataclass(frozen=True)
class Parameter:
    name: str
    doc: str
    check: Callable[[Any], Any]
    continuous: bool = False  # sampled uniformly from a [lo, hi] range (else drawn from a list)


def _number(lo: float, hi: float) -> Callable[[Any], float]:
    def check(value: Any) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
                or not lo <= value <= hi:
            raise ConfigError(f"must be a number {lo:g}..{hi:g}")
        return float(value)
    return check


def _integer(lo: int, hi: int) -> Callable[[Any], int]:
    def check(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise ConfigError(f"must be an integer {lo}..{hi}")
        return value
    return check


def _choice(options: tuple[str, ...]) -> Callable[[Any], str]:
    def check(value: Any) -> str:
        if value not in options:
            raise ConfigError(f"must be one of {', '.join(options)}")
        return str(value)
    return check


def _flag(value: Any) -> bool:
    if not isinstance(value, bool):
        raise ConfigError("must be true or false")
    return value


FAULT_FIELDS = {"kind": str, "at": float, "id": int, "mask": int, "count": int, "delay": float, "sender": str}


def _fault(value: Any) -> Any:
    """``"none"``, or a table ``{kind, at, id, mask, count, delay, sender}`` (``at``: s after the experiment
    starts), or a list of such tables."""
    if value == "none":
        return value
    items = value if isinstance(value, list) else [value]
    out = []
    for item in items:
        if not isinstance(item, dict) or "kind" not in item or "at" not in item:
            raise ConfigError("must be \"none\" or a table {kind, at, ...} (or a list of them)")
        for k, v in item.items():
            kind = FAULT_FIELDS.get(k)
            if kind is None:
                raise ConfigError(f"unknown fault key {k!r} (known: {', '.join(FAULT_FIELDS)})")
            if isinstance(v, bool) or not isinstance(v, kind | int if kind is float else kind):
                raise ConfigError(f"fault {k} must be {kind.__name__}")
        _choice(FAULT_KINDS)(item["kind"])
        _number(0.0, 3600.0)(item["at"])
        _integer(1, 1 << 20)(item.get("count", 1))
        _number(0.0, 10.0)(item.get("delay", 0.0))
        for k in ("id", "mask"):
            if k in item:
                _integer(0, 0x1FFFFFFF)(item[k])
        out.append({k: (float(v) if FAULT_FIELDS[k] is float else v) for k, v in sorted(item.items())})
    return out if isinstance(value, list) else out[0]


PARAMETERS: dict[str, Parameter] = {p.name: p for p in (
    Parameter("controller", "pid: the system file's firmware on every axis; adaptive: adaptive_ct on joints 1-2",
              _choice(CONTROLLERS)),
    Parameter("payload", "kg on the tool axis (the plant's payload)", _number(0.0, 100.0), True),
    Parameter("inertia_mismatch", "the adaptive law's initial a1, a2, a3, j2: (1 + this) x the plant's true values",
              _number(-0.9, 3.0), True),
    Parameter("friction", "the adaptive law's initial friction estimates: Table 2 read at the joint or at the motor",
              _choice(FRICTION_READINGS)),
    Parameter("adaptation", "the adaptive law's gains: example (firmware_models' example, Gamma ~ 0.5, q = 1) or "
              "converging (q = 1000, Gamma from the averaged dynamics along the multisine, 1 s per estimate)",
              _choice(ADAPTATIONS)),
    Parameter("freeze", "the adaptive law's update frozen while either joint's D/A saturates (default true)", _flag),
    Parameter("plant_friction", "the plant applies joint friction (Table 2, joint side) or none", _flag),
    Parameter("trajectory", "step: the seed 000 §5 step of joints 1-2; pe: a persistently exciting multi-sine",
              _choice(TRAJECTORIES)),
    Parameter("duration", "s of bus time the trajectory lasts (logged); default 2 for the step, 20 for pe",
              _number(0.01, 3600.0), True),
    Parameter("settle", "s holding the start pose, servos on, before the trajectory", _number(0.0, 60.0), True),
    Parameter("step", "rad: the step of joints 1 and 2", _number(-2.0, 2.0), True),
    Parameter("pe_amplitude", "rad: the multi-sine's amplitude on each joint", _number(0.0, 1.5), True),
    Parameter("seed", "integer: the multi-sine's phases (and a replicate label)", _integer(0, 2**31 - 1)),
    Parameter("fault", "a bus fault at a time: {kind = drop|delay|error, at = s, id, mask, count, delay, sender}",
              _fault),
)}


def lookup(name: str) -> Parameter:
    if name in PARAMETERS:
        return PARAMETERS[name]
    if m := FIRMWARE_KEY.match(name):
        return Parameter(name, f"firmware parameter {m.group(2)} of axis {m.group(1)}", _number(-1e6, 1e6), True)
    if ADAPTIVE_KEY.match(name):
        return Parameter(name, "adaptive_ct parameter on joints 1-2", _number(-1e6, 1e6), True)
    known = ", ".join([*PARAMETERS, "firmware.N.PARAM", "adaptive.PARAM"])
    raise ConfigError(f"unknown parameter {name!r} (known: {known})")


def check_value(name: str, value: Any) -> Any:
    return lookup(name).check(value)


def describe_parameters() -> list[tuple[str, str]]:
    return [(p.name, p.doc) for p in PARAMETERS.values()] + [
        ("firmware.N.PARAM", "a firmware parameter of axis N (after the controller's choice)"),
        ("adaptive.PARAM", "an adaptive_ct parameter on joints 1-2 (gamma_a1, q, kp1, ...)")]


# ----------------------------------------------------------------------------------------------- applying


@dataclass
class Experiment:
    """What a run does on its system (the parameters' defaults: the seed 000 §5 step with PID)."""

    controller: str = "pid"
    trajectory: str = "step"
    duration: float = 0.0  # 0: the trajectory's default (DEFAULT_DURATION)
    settle: float = 0.1
    step: float = 1.0
    pe_amplitude: float = 0.5
    seed: int = 0
    faults: list[dict[str, Any]] = field(default_factory=list)
    firmware: dict[int, tuple[str, dict[str, float]]] = field(default_factory=dict)
    true_estimates: dict[str, float] = field(default_factory=dict)  # the adaptive law's nu for this plant

    @property
    def joints(self) -> tuple[int, ...]:
        return tuple(a for a in ADAPTIVE_JOINTS if a in self.firmware)


def true_estimates(system: System) -> dict[str, float]:
    """The plant's values of the adaptive law's parameters (firmware_models/adaptive.py): a1 = H11 at
    q2 = 90 deg with joint 1's reflected rotor, a2, a3 of the links, j2 = joint 2's reflected rotor,
    Table 2's friction at the joint (as the plant applies it), for the system's payload."""

    plant = system.plant
    if plant is None or plant.model != "scara":
        return {}
    model: Any = registry.create("scara", payload=plant.payload, rotor_inertia=plant.rotor_inertia)
    axes = model.axes
    friction = plant.friction
    return {"a1": model.a + model.reflected[0], "a2": model.b, "a3": model.c, "j2": model.reflected[1],
            "f1": axes[0].viscous if friction else 0.0, "f2": axes[1].viscous if friction else 0.0,
            "c1": axes[0].coulomb if friction else 0.0, "c2": axes[1].coulomb if friction else 0.0}


def converging(system: System) -> dict[str, float]:
    """q and Gamma for which the estimates converge along the multisine (firmware_models.adaptive.gain_check)."""
    true = true_estimates(system)
    nu = np.array([true[n] for n in ALL_ESTIMATES])
    traj = multisine({1: 0.0, 2: 0.0}, 0.8, 20.0, 0.01)
    kp = (ADAPTIVE_GAINS["kp1"], ADAPTIVE_GAINS["kp2"])
    kv = (ADAPTIVE_GAINS["kv1"], ADAPTIVE_GAINS["kv2"])
    gram = parameter_gram(traj.positions, traj.velocities, traj.accelerations, nu, kp, kv, CONVERGING_Q)
    return {"q": CONVERGING_Q, **converging_gains(gram, CONVERGING_TIME_CONSTANT)}


def adaptive_params(system: System, axis: int, mismatch: float, reading: str,
                    adaptation: str = "converging", freeze: bool = True) -> dict[str, float]:
    """adaptive_ct's parameters for ``axis`` (1 or 2): inertia estimates (1 + mismatch) x the true ones,
    Table 2's friction read at the joint or the motor (f/n^2, c/n at the joint), the demo's error gains,
    the adaptation gains ``adaptation`` names; with ``freeze`` the other joint's volts per N*m, so the
    update stops while either D/A saturates."""

    params = AdaptiveComputedTorqueModel.example_params(system.sample_period)
    true = true_estimates(system)
    for name in ("a1", "a2", "a3", "j2"):
        params[f"{name}_hat"] = max(0.0, (1.0 + mismatch) * true[name])
    for i, joint in enumerate(SCARA_AXES[:2]):
        n = 1.0 if reading == "joint" else joint.ratio  # motor side: f/n^2 and c/n at the joint
        params[f"f{i + 1}_hat"] = joint.viscous / (n * n)
        params[f"c{i + 1}_hat"] = joint.coulomb / n
    params.update(ADAPTIVE_GAINS)
    params["k_volt"] = volts_per_joint_torque(system, system.axis(axis))
    other = ADAPTIVE_JOINTS[1] if axis == ADAPTIVE_JOINTS[0] else ADAPTIVE_JOINTS[0]
    present = any(ax.axis == other for ax in system.axes)  # alone, the other joint is at rest: no D/A
    params["k_volt_other"] = volts_per_joint_torque(system, system.axis(other)) if freeze and present else 0.0
    if adaptation == "converging":
        params.update(converging(system))
    return params


def configure(base: System, params: dict[str, Any]) -> tuple[System, Experiment]:
    """The system and the experiment of one run (``params`` already checked by :func:`check_value`)."""
    # a campaign loads the machine on purpose (a pool of runs beside each other): more time to start
    system = replace(base, supervise=replace(base.supervise,
                                             ready_timeout=max(base.supervise.ready_timeout, READY_TIMEOUT)))
    if system.plant is not None:
        plant = system.plant
        if "payload" in params:
            plant = replace(plant, payload=float(params["payload"]))
        if "plant_friction" in params:
            plant = replace(plant, friction=bool(params["plant_friction"]))
        system = replace(system, plant=plant)
    exp = Experiment()
    for key in ("controller", "trajectory", "duration", "settle", "step", "pe_amplitude", "seed"):
        if key in params:
            setattr(exp, key, params[key])
    exp.duration = exp.duration or DEFAULT_DURATION[exp.trajectory]
    fault = params.get("fault", "none")
    exp.faults = [] if fault == "none" else list(fault) if isinstance(fault, list) else [fault]
    for ax in system.axes:
        if ax.firmware is not None:
            exp.firmware[ax.axis] = (ax.firmware.model, dict(ax.firmware.params))
    if exp.controller == "adaptive":
        if system.plant is None or system.plant.model != "scara":
            raise ConfigError("controller = adaptive needs the SCARA plant")
        exp.true_estimates = true_estimates(system)
        overrides = {m.group(1): float(v) for k, v in params.items() if (m := ADAPTIVE_KEY.match(k))}
        for axis in ADAPTIVE_JOINTS:
            if any(ax.axis == axis for ax in system.axes):
                p = adaptive_params(system, axis, float(params.get("inertia_mismatch", -0.2)),
                                    str(params.get("friction", "joint")), str(params.get("adaptation", "converging")),
                                    bool(params.get("freeze", True)))
                exp.firmware[axis] = ("adaptive_ct", {**p, **overrides})
    for key, value in params.items():
        if m := FIRMWARE_KEY.match(key):
            axis = int(m.group(1))
            if axis not in exp.firmware:
                raise ConfigError(f"{key}: axis {axis} runs no firmware in this system")
            exp.firmware[axis][1][m.group(2)] = float(value)
    return system, exp
