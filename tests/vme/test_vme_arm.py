"""The support modules' arm dynamics in local floats (hil/vme/arm.py) against the generic path they restate
(hil.plant.uniq's mass matrix and bias, the friction, hil.plant.model.solve): the same bits on the same inputs."""

from __future__ import annotations

import math
import random
import struct

import pytest

from hil.plant.model import solve
from hil.vme.arm import ArmModel, solve_block


def bits(values: list[float] | tuple[float, ...]) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)


def cases(seed: int, n: int) -> list[tuple[list[float], list[float], list[float]]]:
    rnd = random.Random(seed)
    out = []
    for _ in range(n):
        q = [rnd.uniform(-3.2, 3.2) for _ in range(3)]
        w = [rnd.choice((0.0, -0.0, rnd.uniform(-3.0, 3.0), rnd.uniform(-1e-3, 1e-3))) for _ in range(3)]
        x = [rnd.choice((0.0, -0.0, rnd.uniform(-400.0, 400.0))) for _ in range(3)]
        out.append((q, w, x))
    return out


@pytest.mark.parametrize("payload", [0.0, 15.0])
def test_inverse_and_acceleration_give_the_generic_paths_bits(payload: float) -> None:
    arm = ArmModel(payload, (0.0, -1.5707963, 0.0))
    for q, w, x in cases(int(payload) + 1, 4000):
        assert bits(arm.inverse(q, w, x)) == bits(arm.inverse_generic(q, w, x)), (q, w, x)
        assert bits(arm.acceleration(q, w, x)) == bits(arm.acceleration_generic(q, w, x)), (q, w, x)


def test_the_block_solve_pivots_as_the_generic_one() -> None:
    rnd = random.Random(7)
    for _ in range(4000):
        m22, m23, m33 = (rnd.choice((0.0, rnd.uniform(-5, 5), rnd.uniform(-1e-3, 1e-3))) for _ in range(3))
        m11 = rnd.choice((rnd.uniform(0.1, 5), -rnd.uniform(0.1, 5), 5e-324, math.nan))
        r = [rnd.choice((0.0, -0.0, rnd.uniform(-10, 10))) for _ in range(3)]
        try:
            want: list[float] | str = solve([[m11, 0.0, 0.0], [0.0, m22, m23], [0.0, m23, m33]], r)
        except ZeroDivisionError as exc:
            want = str(exc)
        try:
            got: tuple[float, ...] | str = solve_block(m11, m22, m23, m33, *r)
        except ZeroDivisionError as exc:
            got = str(exc)
        if isinstance(want, str) or isinstance(got, str):
            assert got == want, (m11, m22, m23, m33, r)
        else:
            assert bits(got) == bits(want), (m11, m22, m23, m33, r)
