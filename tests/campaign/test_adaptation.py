"""The adaptation gains (issue 15 part 4): why seed 000's estimates barely move, and gains that converge.

The check is the averaged parameter-error dynamics of firmware_models.adaptive (gain_check): along a
persistently exciting trajectory every mode must decay, and the forward-Euler update must be stable.
Then the law itself, on the real plant model (hil.plant's SCARA with the reflected rotors, Table 2
friction, RK4), closed in-process at 1 ms: the inertial estimates' relative error must halve in 20 s
with the converging gains, and barely change with the example ones.
"""

from __future__ import annotations

import numpy as np
import pytest

from firmware_models.adaptive import ALL_ESTIMATES, AdaptiveComputedTorqueModel, gain_check, parameter_gram
from firmware_models.base import SampleInputs
from hil.campaign.metrics import INERTIAL, relative_error
from hil.campaign.params import ADAPTIVE_GAINS, CONVERGING_Q, adaptive_params, converging, true_estimates
from hil.campaign.trajectory import multisine
from hil.host.system import load_system
from hil.plant import registry
from hil.plant.integrator import Plant

T = 0.001
KP = (ADAPTIVE_GAINS["kp1"], ADAPTIVE_GAINS["kp2"])
KV = (ADAPTIVE_GAINS["kv1"], ADAPTIVE_GAINS["kv2"])


@pytest.fixture(scope="module")
def gram() -> np.ndarray:
    true = true_estimates(load_system("scara"))
    traj = multisine({1: 0.0, 2: 0.0}, 0.8, 20.0, 0.01)
    return parameter_gram(traj.positions, traj.velocities, traj.accelerations,
                          np.array([true[n] for n in ALL_ESTIMATES]), KP, KV, CONVERGING_Q)


def test_the_example_gains_converge_in_days_and_the_converging_ones_in_seconds(gram: np.ndarray) -> None:
    example = AdaptiveComputedTorqueModel.example_params()
    ex = {n: example.get(f"gamma_{n}", 0.0) / CONVERGING_Q for n in ALL_ESTIMATES}  # G was built with q = 1000
    slow = gain_check(gram, ex, T, KP, KV)
    assert slow.rates[0] <= 0.0 and slow.rates[1] < 1e-5  # j2 not adapted; the next mode: days
    gains = converging(load_system("scara"))
    check = gain_check(gram, {n: gains[f"gamma_{n}"] for n in ALL_ESTIMATES}, T, KP, KV)
    assert check.converges, check
    assert check.slowest_time_constant < 60.0 and check.euler_margin < 0.01 and check.bandwidth_ratio < 0.5, check


def closed_loop(adaptation: str, seconds: float = 20.0, mismatch: float = -0.3) -> tuple[float, float]:
    """Relative error of the inertial estimates at the start and after ``seconds`` on the multisine."""
    system = load_system("scara")
    params = adaptive_params(system, 1, mismatch, "joint", adaptation)
    card = AdaptiveComputedTorqueModel(params, T)
    plant_model = registry.create("scara", payload=system.plant.payload if system.plant else None,
                                  rotor_inertia=system.plant.rotor_inertia if system.plant else None)
    plant = Plant(plant_model, active=[0, 1], q0=[0.0, 0.0, 0.175, 0.0])
    traj = multisine({1: 0.0, 2: 0.0}, 0.8, seconds, T)
    true = true_estimates(system)
    first = relative_error({n: card.state()[f"{n}_hat"] for n in INERTIAL}, true)
    prev = (0.0, 0.0)
    for k in range(traj.samples):
        r = (float(traj.positions[k, 0]), float(traj.positions[k, 1]))
        rd = (float(traj.velocities[k, 0]), float(traj.velocities[k, 1]))
        rdd = ((rd[0] - prev[0]) / T, (rd[1] - prev[1]) / T) if k else (0.0, 0.0)
        prev = rd
        q, v = (plant.q[0], plant.q[1]), (plant.v[0], plant.v[1])
        out = card.step(SampleInputs(k, T, r[0], rd[0], rdd[0], q[0], v[0], 1, q, v, r, rd, rdd)).diagnostics
        for i, name in enumerate(("tau1", "tau2")):
            plant.set_motor_torque(i, out[name] * plant.ratio[i])
        plant.advance(T)
    return first, relative_error({n: card.state()[f"{n}_hat"] for n in INERTIAL}, true)


@pytest.mark.timeout(300)
@pytest.mark.slow
def test_the_converging_gains_halve_the_parameter_error_on_the_plant() -> None:
    first, last = closed_loop("converging")
    assert last < 0.5 * first, (first, last)


@pytest.mark.timeout(300)
@pytest.mark.slow
def test_the_example_gains_leave_the_estimates_where_they_started() -> None:
    first, last = closed_loop("example")
    assert last > 0.9 * first, (first, last)


def saturating_step(freeze: bool, step: float = 1.5, seconds: float = 2.0) -> tuple[float, int, int]:
    """A step of joints 1-2 with the converging gains, the plant driven by the D/A's saturated torque:
    the inertial estimates' relative error at the end, the samples a D/A saturated, the frozen updates."""
    system = load_system("scara")
    params = [adaptive_params(system, axis, -0.3, "joint", "converging", freeze) for axis in (1, 2)]
    cards = [AdaptiveComputedTorqueModel(p, T) for p in params]
    plant_model = registry.create("scara", payload=system.plant.payload if system.plant else None,
                                  rotor_inertia=system.plant.rotor_inertia if system.plant else None)
    plant = Plant(plant_model, active=[0, 1], q0=[0.0, 0.0, 0.175, 0.0])
    r, zero = (step, step), (0.0, 0.0)
    saturated = 0
    for k in range(round(seconds / T)):
        q, v = (plant.q[0], plant.q[1]), (plant.v[0], plant.v[1])
        outs = [card.step(SampleInputs(k, T, r[i], 0.0, 0.0, q[i], v[i], i + 1, q, v, r, zero, zero))
                for i, card in enumerate(cards)]
        saturated += any(o.saturated for o in outs)
        for i, out in enumerate(outs):  # what the drive gets: the clamped volts, back to joint torque
            plant.set_motor_torque(i, out.command_volts / params[i]["k_volt"] * plant.ratio[i])
        plant.advance(T)
    assert cards[0].state() == cards[1].state()  # both cards froze in the same samples
    true = true_estimates(system)
    return relative_error({n: cards[0].state()[f"{n}_hat"] for n in INERTIAL}, true), saturated, \
        cards[0].frozen_updates


@pytest.mark.timeout(120)
def test_the_estimates_do_not_wind_up_while_a_dac_saturates() -> None:
    """A 1.5 rad step at 2 kg saturates joint 2's D/A (in-process 11 samples with the freeze, 38
    without): frozen, the estimates end at a relative error of 1.04, free 1.99 (the rest of the
    drift is the step's own error, which the converging gains are not for: docs/campaigns.md)."""
    frozen_error, frozen_saturated, frozen = saturating_step(True)
    free_error, free_saturated, none = saturating_step(False)
    assert none == 0 and free_saturated > 0
    assert frozen == frozen_saturated > 0  # every saturated sample, and only those, left the estimates alone
    assert frozen_error < 0.7 * free_error, (frozen_error, free_error)
