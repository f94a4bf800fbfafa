"""adaptive_ct freezes its update while a D/A saturates (k_volt_other set): the estimates do not wind up.

The Lyapunov argument behind the update (firmware_models/adaptive.py) assumes the law's torque is
applied; a saturated D/A applies less, and the update would integrate an error the law did not cause.
Both cards must freeze in the same samples, or their estimates part.
"""

from __future__ import annotations

import math

from firmware_models.adaptive import ALL_ESTIMATES, AdaptiveComputedTorqueModel
from firmware_models.base import SampleInputs

T = 0.001
K_VOLT = (0.005, 0.08)  # V per N*m of joints 1 and 2 (joint 1: 10 V at 2000 N*m)


def cards(freeze: bool) -> list[AdaptiveComputedTorqueModel]:
    base = AdaptiveComputedTorqueModel.example_params() | {"gamma_j2": 0.5, "j2_hat": 0.3, "q": 100.0}  # a fast update
    return [AdaptiveComputedTorqueModel(base | {"k_volt": K_VOLT[i], "k_volt_other": K_VOLT[1 - i] if freeze else 0.0})
            for i in (0, 1)]


def inputs(k: int, axis: int, r: tuple[float, float]) -> SampleInputs:
    """Both joints moving through a sine near the origin, the setpoints ``r`` away."""
    q = (0.1 * math.sin(3 * k * T), 0.8 + 0.1 * math.cos(2 * k * T))
    qd = (0.3 * math.cos(3 * k * T), -0.2 * math.sin(2 * k * T))
    zero = (0.0, 0.0)
    i = axis - 1
    return SampleInputs(k, T, r[i], 0.0, 0.0, q[i], qd[i], axis, q, qd, r, zero, zero)


def run(models: list[AdaptiveComputedTorqueModel], r: tuple[float, float], samples: int = 300) -> list[bool]:
    """Step both cards ``samples`` times; which card saturated in each sample (any of the two)."""
    sat = []
    for k in range(samples):
        outs = [m.step(inputs(k, axis, r)) for axis, m in enumerate(models, start=1)]
        sat.append(any(o.saturated for o in outs))
    return sat


def estimates(model: AdaptiveComputedTorqueModel) -> list[float]:
    return [model.state()[f"{n}_hat"] for n in ALL_ESTIMATES]


def test_saturated_samples_leave_the_estimates_where_they_were() -> None:
    models = cards(freeze=True)
    start = estimates(models[0])
    saturated = run(models, (3.0, 3.8))  # ~3 rad error: both D/As far beyond 10 V
    assert all(saturated)
    assert estimates(models[0]) == start and estimates(models[1]) == start
    assert models[0].frozen_updates == models[1].frozen_updates == len(saturated)


def test_without_the_freeze_the_same_samples_wind_the_estimates_up() -> None:
    models = cards(freeze=False)
    start = estimates(models[0])
    assert all(run(models, (3.0, 3.8)))
    moved = max(abs(a - b) / max(abs(b), 1e-9) for a, b in zip(estimates(models[0]), start, strict=True))
    assert moved > 0.01, moved  # the same error moves some estimate by more than 1 %
    assert models[0].frozen_updates == 0


def test_one_joints_saturation_freezes_both_cards_alike() -> None:
    """Only joint 2's D/A saturates: card 1 (its own command in range) freezes too, from k_volt_other."""
    models = cards(freeze=True)
    own = [False, False]
    for k in range(300):
        r = (0.1 * math.sin(3 * k * T) + 0.01, 0.8 + 0.1 * math.cos(2 * k * T) + (2.0 if k % 50 < 25 else 0.01))
        outs = [m.step(inputs(k, axis, r)) for axis, m in enumerate(models, start=1)]
        own = [own[i] or outs[i].saturated for i in (0, 1)]
        assert not outs[0].saturated  # joint 1's command stays in range throughout
    assert own == [False, True]
    assert 0 < models[0].frozen_updates == models[1].frozen_updates < 300
    assert models[0].state() == models[1].state()  # the estimates moved alike in the unsaturated samples
    assert estimates(models[0]) != estimates(cards(True)[0])


def test_in_range_commands_adapt_as_without_the_freeze() -> None:
    """Off saturation the freeze changes nothing: the same estimates, bit for bit."""
    frozen, free = cards(freeze=True), cards(freeze=False)
    r = (0.02, 0.81)
    assert not any(run(frozen, r)) and not any(run(free, r))
    assert frozen[0].state() == free[0].state() and frozen[0].frozen_updates == 0
    assert estimates(frozen[0]) != estimates(cards(True)[0])  # and they did adapt
