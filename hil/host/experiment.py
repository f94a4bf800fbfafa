"""The seed 000 §5 experiment: a 1 rad step on joints 1 and 2 of the SCARA under a 2 kg payload.

    result = run_step(load_system("scara"), "adaptive", out_dir=Path("demo-output"))
    result.metrics[1].settling_time

One run starts the system from nothing (:meth:`hil.host.Host.up`, lock-step time from the system
file), records the CAN traffic, downloads the controller of each axis (the system file's PID, or
for ``adaptive`` the adaptive computed-torque law on joints 1 and 2 and the file's PID on joints 3
and 4), switches the servos on holding the start pose, waits ``settle`` s, logs every sample while
the setpoints of joints 1 and 2 step by ``step`` rad and are held for ``duration`` s, stops
everything, and computes the step figures (:mod:`hil.host.analysis`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.host.analysis import StepMetrics, step_metrics
from hil.host.scales import gear_ratio, volts_per_joint_torque
from hil.host.session import Host
from hil.host.system import System

CONTROLLERS = ("pid", "adaptive")
STEP_JOINTS = (1, 2)
ADAPTIVE_GAINS = {"kp1": 50.0, "kp2": 50.0, "kv1": 14.14, "kv2": 14.14}  # omega_n = 7.07 rad/s, zeta = 1, as the PID


def adaptive_params(system: System, axis: int) -> dict[str, float]:
    """Adaptive computed-torque parameters for ``axis`` (1 or 2) of the SCARA.

    The initial inertia estimates are the model's example (seed 000 Tables 1-2 with the payload)
    plus the reflected rotor inertia of the system file (joint 1's in a1, joint 2's in j2), all 20 %
    low (the parameter uncertainty of the seed's test); the friction estimates are Table 2's
    joint-side values, as the plant applies them; the error gains match the PID's bandwidth; the
    torque-to-volts factor is the axis's drive and gear (:func:`volts_per_joint_torque`), and the
    other joint's, so the update freezes while either D/A saturates.
    """
    from firmware_models.adaptive import AdaptiveComputedTorqueModel

    params = AdaptiveComputedTorqueModel.example_params(system.sample_period)
    rotor = system.plant.rotor_inertia if system.plant is not None and system.plant.rotor_inertia else (0.0, 0.0)
    reflected = [rotor[i] / gear_ratio(system, system.axis(i + 1)) ** 2 for i in (0, 1)]
    # joint 1's rotor adds to H11 only (a1); joint 2's to H22 only, which is j2 (a3 is in H12 too)
    params["a1_hat"] += 0.8 * reflected[0]
    params["j2_hat"] = 0.8 * reflected[1]
    params.update({"f1_hat": 0.000759, "f2_hat": 0.000328, "c1_hat": 0.06867, "c2_hat": 0.05150})
    params.update(ADAPTIVE_GAINS)
    params["k_volt"] = volts_per_joint_torque(system, system.axis(axis))
    params["k_volt_other"] = volts_per_joint_torque(system, system.axis(3 - axis))  # freeze while a D/A saturates
    return params


def firmware_for(system: System, controller: str) -> dict[int, tuple[str, dict[str, float]]]:
    """The (model, params) each axis gets for ``controller``."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, got {controller!r}")
    out: dict[int, tuple[str, dict[str, float]]] = {}
    for ax in system.axes:
        if ax.firmware is not None:
            out[ax.axis] = (ax.firmware.model, dict(ax.firmware.params))
    if controller == "adaptive":
        for axis in STEP_JOINTS:
            out[axis] = ("adaptive_ct", adaptive_params(system, axis))
    return out


@dataclass
class StepRun:
    controller: str
    columns: dict[str, np.ndarray]
    metrics: dict[int, StepMetrics]
    t_step: float
    mat: Path | None
    csv: Path | None
    can_log: Path | None
    wall_seconds: float
    emulated_seconds: float


def run_step(system: System, controller: str, out_dir: Path | None = None, *, step: float = 1.0,
             settle: float = 0.1, duration: float = 2.0, record: bool = True,
             progress: Callable[[str], None] | None = None, tag: str | None = None) -> StepRun:
    """One run of the experiment (see the module docstring)."""
    import time

    say = progress or (lambda text: None)
    tag = tag or controller
    can_log = out_dir / f"can-{tag}.log" if (out_dir is not None and record) else None
    wall0 = time.monotonic()
    say(f"{controller}: starting {len(system.axes)} cards, {len(system.axes)} drives, plant and bus")
    with Host.up(system, record=can_log, download=False) as host:
        say(f"{controller}: downloading")
        for axis, (model, params) in sorted(firmware_for(system, controller).items()):
            host.download(axis, model, params)
        host.servo_on()
        host.run(settle)
        start = {a: host.setpoint(a) for a in STEP_JOINTS}
        target = {a: start[a] + step for a in STEP_JOINTS}
        signals = [f"{s}{a}" for a in (1, 2, 3, 4) if a <= len(system.axes)
                   for s in ("setpoint", "position", "error", "velocity", "dac")]
        host.start_log(signals)
        host.tick()  # one sample at the old setpoint: the step happens at this instant
        t_step = host.instant
        say(f"{controller}: {step:g} rad step on joints {', '.join(map(str, STEP_JOINTS))}, {duration:g} s")
        host.step(target, duration)
        logger = host.stop_log()
        emulated = host.instant
        mat = csv = None
        if out_dir is not None:
            mat, csv = logger.save(out_dir / f"signals-{tag}.mat")
        cols = logger.columns()
    metrics = {a: step_metrics(cols["t"], cols[f"position{a}"], target[a], start[a], t_step) for a in STEP_JOINTS}
    return StepRun(controller, cols, metrics, t_step, mat, csv, can_log, time.monotonic() - wall0, emulated)


def compare(runs: Mapping[str, StepRun]) -> dict[int, dict[str, float]]:
    """Per joint: the ratio adaptive/PID of max, rms and final error (below 1: adaptive better)."""
    out: dict[int, dict[str, float]] = {}
    pid, ada = runs["pid"], runs["adaptive"]
    for a in STEP_JOINTS:
        p, q = pid.metrics[a], ada.metrics[a]
        out[a] = {"max": q.max_error / p.max_error, "rms": q.rms_error / p.rms_error,
                  "final": q.final_error / p.final_error if p.final_error else float("inf")}
    return out
