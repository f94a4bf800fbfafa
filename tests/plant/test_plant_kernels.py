"""The models' fused kernels give exactly the generic path's trajectory (same operations, same order); the
Python loop's paths, so the plants here are not compiled (tests/plant/test_plant_compiled.py compares those)."""

from __future__ import annotations

import math

import pytest

from hil.plant import Plant, registry


@pytest.mark.parametrize(("name", "q0", "amps", "active"), [
    ("scara", [0.0, 0.5, 0.175, 0.0], [0.05, 0.03, 0.2, 0.001], None),  # the quill resting on its stop
    ("scara", [1.9, 2.4, 0.1, 6.0], [0.4, 0.3, 0.6, 0.05], None),  # hard into the stops: impacts, locks
    ("scara", [0.0, 0.5, 0.175, 0.0], [0.05, 0.0, 0.0, 0.0], [0]),  # braked axes
    ("uniq", [0.0, 0.3, 0.5], [0.2, 2.2, 0.8], None),
    ("uniq", [0.0, 0.3, 0.5], [0.0, 0.0, 0.0], None),  # falls onto its stops
])
def test_the_kernels_reproduce_the_generic_path_bit_for_bit(name: str, q0: list[float], amps: list[float],
                                                             active: list[int] | None) -> None:
    fast = Plant(registry.create(name), q0=q0, active=active, compiled=False)
    generic = Plant(registry.create(name), q0=q0, active=active, compiled=False)
    assert fast._kernels is not None
    generic._kernels = None
    for k in range(600):
        for plant in (fast, generic):
            for j in plant.active:
                plant.set_motor_torque(j, amps[j] * math.sin(2 * math.pi * 2.0 * k * 1e-3 + j))
            plant.advance(1e-3)
        assert fast.q == generic.q and fast.v == generic.v, k
    assert fast.stop_hits == generic.stop_hits
    assert any(v != 0.0 for v in fast.v) or name == "uniq"


def test_the_kernels_honour_the_lock_flags() -> None:
    model = registry.create("scara")
    plant = Plant(model)
    kernels = plant._kernels
    assert kernels is not None
    q, v, tau = [0.1, 0.2, 0.05, 0.3], [0.5, -0.2, 0.1, 1.0], [1.0, -2.0, 3.0, 0.1]
    free = kernels.accel(q, v, tau, ())
    locked = kernels.accel(q, v, tau, (False, False, True, False))
    assert locked[2] == 0.0 and free[2] != 0.0
    assert locked[:2] == free[:2] and locked[3] == free[3]  # d3 is its own block: the others are unchanged


@pytest.mark.parametrize(("q0", "amps", "active"), [
    ([0.0, 0.5, 0.175, 0.0], [0.05, 0.0, 0.0, 0.0], [0]),  # theta1 alone, the others braked (the 1-axis system)
    ([1.9, 0.5, 0.175, 0.0], [0.4, 0.0, 0.0, 0.0], [0]),  # into its stop: impacts, pressed locks
    ([0.0, 2.4, 0.1, 0.0], [0.0, 0.3, 0.0, 0.0], [1]),  # theta2 alone
    ([0.0, 0.5, 0.175, -6.0], [0.0, 0.0, 0.0, 0.05], [3]),  # theta4 alone, near its stop
])
def test_the_single_axis_path_reproduces_the_constrained_solve_bit_for_bit(q0: list[float], amps: list[float],
                                                                          active: list[int]) -> None:
    fast = Plant(registry.create("scara"), q0=q0, active=active, compiled=False)
    generic = Plant(registry.create("scara"), q0=q0, active=active, compiled=False)
    generic.single_axis_path = False
    used = 0
    for k in range(600):
        for plant in (fast, generic):
            for j in plant.active:
                plant.set_motor_torque(j, amps[j] * math.sin(2 * math.pi * 2.0 * k * 1e-3 + j))
            plant.advance(1e-3)
        assert fast.q == generic.q and fast.v == generic.v, k
        used = sum(p.single >= 0 for p in fast._plans.values())
    assert used and not any(p.single >= 0 for p in generic._plans.values())
    assert fast.stop_hits == generic.stop_hits
