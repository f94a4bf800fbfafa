"""The compiled sub-step loop (hil/plant/_step.c) against the Python one, to the last bit: the same torques,
brakes and steps on two plants, one per path, and the state compared after every advance (as float.hex,
so that even a zero's sign counts), with the stop impacts counted alike and the same errors raised."""

from __future__ import annotations

import importlib.util
import math
import os
import random
import subprocess
import sys

import pytest

from hil.plant import Plant, Scara, Uniq, registry
from hil.plant import integrator as integrator_module
from hil.plant.model import Model

COMPILED = integrator_module._native is not None
BUILT = importlib.util.find_spec("hil.plant._step") is not None
needs_compiled = pytest.mark.skipif(not COMPILED, reason="hil.plant._step is not built (setup.py found no C "
                                                         "compiler) or HIL_PURE_PYTHON is set")

Step = tuple[str, tuple[object, ...]]


def state(plant: Plant) -> tuple[object, ...]:
    return (*(x.hex() for x in plant.q + plant.v), plant.time.hex(), plant.stop_hits, sorted(plant.braked))


def script(model: Model, rnd: random.Random, samples: int, active: tuple[int, ...]) -> list[Step]:
    """A random but reproducible run of what the drives do to the plant: torques that change every sample
    (slow sines, steps, full-scale pushes into the stops either way, zero), brakes engaged and released,
    overrun samples (2 and 3 periods at once), odd periods."""
    out: list[Step] = []
    scale = [rnd.choice((0.0, 0.01, 0.05, 0.2, 0.6)) for _ in range(model.n)]
    phase = [rnd.uniform(0.0, 2 * math.pi) for _ in range(model.n)]
    for k in range(samples):
        for j in active:
            r = rnd.random()
            if r < 0.02:
                scale[j] = rnd.choice((0.0, 0.01, 0.05, 0.2, 0.6, 3.0))  # 3 N*m motor side: hard into a stop
            torque = scale[j] * math.sin(2 * math.pi * 2.0 * k * 1e-3 + phase[j])
            out.append(("torque", (j, torque if r > 0.005 else -scale[j])))
        if rnd.random() < 0.01:
            out.append(("brake", (rnd.choice(active), rnd.random() < 0.6)))
        dt = rnd.choice((1e-3,) * 20 + (2e-3, 3e-3, 0.37e-3, 0.0))
        out.append(("advance", (dt,)))
    return out


def play(plant: Plant, steps: list[Step]) -> list[tuple[object, ...]]:
    states = []
    for what, args in steps:
        if what == "torque":
            plant.set_motor_torque(*args)  # type: ignore[arg-type]
        elif what == "brake":
            plant.set_brake(*args)  # type: ignore[arg-type]
        else:
            plant.advance(*args)  # type: ignore[arg-type]
            states.append(state(plant))
    return states


def random_plants(name: str, seed: int) -> tuple[Plant, Plant, list[Step]]:
    """Two plants of one random configuration (payload, rotor inertia, driven axes, start near or on the
    stops, moving or not, friction on or off, the sub-step), one compiled, one not, and a script for both."""
    rnd = random.Random(seed)
    payload = rnd.choice((None, 0.0, 5.0))
    rotor = None if rnd.random() < 0.5 else [rnd.choice((0.0, 6e-5, 5e-4)) for _ in range(4 if name == "scara" else 3)]
    model = registry.create(name, payload=payload, rotor_inertia=rotor)
    n = model.n
    active = tuple(sorted(rnd.sample(range(n), rnd.randint(1, n))))
    q0 = []
    for a in model.axes:
        q0.append(rnd.choice((a.lower, a.upper, rnd.uniform(a.lower, a.upper), 0.0 if a.lower <= 0.0 else a.lower)))
    v0 = [rnd.choice((0.0, 0.0, rnd.uniform(-1.0, 1.0))) for _ in range(n)]
    options = {"q0": q0, "v0": v0, "active": active, "friction": rnd.random() < 0.85,
               "max_step": rnd.choice((0.25e-3, 0.25e-3, 0.5e-3, 0.1e-3))}
    compiled = Plant(registry.create(name, payload=payload, rotor_inertia=rotor), **options)  # type: ignore[arg-type]
    pure = Plant(registry.create(name, payload=payload, rotor_inertia=rotor), compiled=False,
                 **options)  # type: ignore[arg-type]
    return compiled, pure, script(model, rnd, 700, active)


@needs_compiled
@pytest.mark.parametrize("name", ["scara", "uniq"])
@pytest.mark.parametrize("seed", range(10))
def test_the_compiled_loop_gives_the_python_loops_doubles_bit_for_bit(name: str, seed: int) -> None:
    compiled, pure, steps = random_plants(name, 100 * seed + len(name))
    assert compiled.compiled and not pure.compiled
    got, want = play(compiled, steps), play(pure, steps)
    first = next((k for k, (a, b) in enumerate(zip(got, want, strict=True)) if a != b), None)
    assert first is None, (first, got[first], want[first])  # type: ignore[index]


@needs_compiled
@pytest.mark.parametrize(("name", "q0", "amps", "active", "brakes"), [
    ("scara", [0.0, 0.5, 0.175, 0.0], [0.05, 0.03, 0.2, 0.001], None, ()),  # the quill pressed on its stop
    ("scara", [1.9, 2.4, 0.1, 6.0], [0.4, 0.3, 0.6, 0.05], None, ()),  # hard into the stops: impacts, locks
    ("scara", [0.0, 0.5, 0.175, 0.0], [0.05, 0.0, 0.0, 0.0], [0], ()),  # one free axis (the 1-axis system)
    ("scara", [1.9, 0.5, 0.175, 0.0], [0.4, 0.3, 0.0, 0.05], None, (0,)),  # three free axes of a split block
    ("scara", [1.9, 2.4, 0.1, 6.0], [0.4, 0.3, 0.6, 0.05], None, (3,)),  # the same into the stops
    ("scara", [1.9, 2.4, 0.1, 6.0], [0.4, 0.3, 0.6, 0.05], None, (0, 3)),  # two free axes of a split block
    ("uniq", [0.0, 0.3, 0.5], [0.2, 2.2, 0.8], None, ()),
    ("uniq", [0.0, 0.3, 0.5], [0.0, 0.0, 0.0], None, ()),  # falls onto its stops
    ("uniq", [0.0, 0.3, 0.5], [0.2, 2.2, 0.8], None, (1,)),  # the elbow alone in its block
    ("uniq", [2.9, 1.7, 2.7], [0.9, 2.2, 0.8], None, (0, 2)),  # the shoulder alone, on its stop
])
def test_the_paths_of_each_lock_give_the_python_bits(name: str, q0: list[float], amps: list[float],
                                                     active: list[int] | None, brakes: tuple[int, ...]) -> None:
    plants = [Plant(registry.create(name), q0=q0, active=active, compiled=c) for c in (True, False)]
    for plant in plants:
        for j in brakes:
            plant.set_brake(j, True)
    for k in range(800):
        for plant in plants:
            for j in plant.active:
                if j not in plant.braked:
                    plant.set_motor_torque(j, amps[j] * math.sin(2 * math.pi * 2.0 * k * 1e-3 + j))
            plant.advance(1e-3)
        assert state(plants[0]) == state(plants[1]), k
    assert any(v != 0.0 for v in plants[1].v) or name == "uniq"


@needs_compiled
def test_a_runaway_state_raises_as_the_python_loop_does() -> None:
    """An infinite torque makes the state infinite and then the sine of it a math domain error: the compiled
    loop raises the same error at the same sub-step and leaves the same state behind."""
    results = []
    for compiled in (True, False):
        plant = Plant(Scara(), q0=[0.0, 0.5, 0.1, 0.0], compiled=compiled)
        plant.tau_motor[1] = math.inf
        error = None
        for _ in range(5):
            try:
                plant.advance(1e-3)
            except (ValueError, ZeroDivisionError) as exc:
                error = (type(exc), str(exc))
                break
        results.append((error, state(plant)))
    assert results[0] == results[1] and results[0][0] is not None


@needs_compiled
def test_the_compiled_loop_refuses_bad_arguments_with_an_error() -> None:
    native = integrator_module._native
    plant = Plant(Uniq())
    stepper = plant._stepper
    with pytest.raises(TypeError):
        stepper.advance()
    with pytest.raises(TypeError):
        stepper.advance((0.0,) * 3, plant.v, plant.tau_motor, plant.braked, 4, 2.5e-4)  # a tuple, not a list
    with pytest.raises(TypeError):
        stepper.advance([0.0] * 4, plant.v, plant.tau_motor, plant.braked, 4, 2.5e-4)  # four values for three axes
    with pytest.raises(ValueError):
        stepper.advance(plant.q, plant.v, plant.tau_motor, {5}, 4, 2.5e-4)  # no axis 5
    args = (plant._fv, plant._fc, plant._inv_vc, plant._lower, plant._upper, plant.model.reflected, plant._inv_ratio,
            plant.active, [1, 6], True)
    name, constants = Uniq().compiled_dynamics() or ("", ())
    with pytest.raises(ValueError):
        native.Stepper("delta", constants, *args)  # no compiled dynamics of that name
    with pytest.raises(ValueError):
        native.Stepper(name, constants[:-1], *args)  # a constant short
    assert plant.q == [0.0] * 3


def test_hil_pure_python_and_other_models_select_the_python_loop() -> None:
    class Stiffer(Uniq):  # changes the dynamics: the compiled ones are not its own
        def compiled_dynamics(self) -> None:
            return None

    assert not Plant(Stiffer()).compiled and not Plant(Scara(), compiled=False).compiled
    assert Plant(Scara()).compiled == COMPILED
    probe = "from hil.plant import Plant, Scara; print(Plant(Scara()).compiled)"
    env = {k: v for k, v in os.environ.items() if k != "HIL_PURE_PYTHON"}
    runs = {flag: subprocess.run([sys.executable, "-c", probe], env=env | extra, capture_output=True, text=True,
                                 timeout=60, check=True).stdout.strip()
            for flag, extra in (("pure", {"HIL_PURE_PYTHON": "1"}), ("default", {}))}
    assert runs == {"pure": "False", "default": str(BUILT)}
