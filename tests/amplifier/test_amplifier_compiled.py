"""The compiled switching-interval loop (hil/amplifier/_rl.c) against the pure-Python one, to the last bit:
the same commands on two amplifiers, one per path, and every state the amplifier keeps compared after every
step (as float.hex, so that even a zero's sign counts)."""

from __future__ import annotations

import importlib.util
import os
import random
import subprocess
import sys

import pytest

from hil.amplifier import BusParams, Connection, MotorParams, PwmAmplifier
from hil.amplifier import amplifier as amplifier_module

COMPILED = amplifier_module._native is not None
BUILT = importlib.util.find_spec("hil.amplifier._rl") is not None
needs_compiled = pytest.mark.skipif(not COMPILED, reason="hil.amplifier._rl is not built (setup.py found no C "
                                                         "compiler) or HIL_PURE_PYTHON is set")


def state(amp: PwmAmplifier, torque: float) -> tuple[object, ...]:
    floats = (torque, amp.current, amp.mean_current, amp.bus_voltage, amp.bus_current, amp.temperature,
              amp.shunt_energy, amp.time, amp._in_period)
    return (*(x.hex() for x in floats), amp._state, amp.powered)


def script(seed: int, steps: int) -> list[tuple[str, tuple[object, ...]]]:
    """A random but reproducible sequence of what a card and the mechanics do to an amplifier: commands of
    any count, direction, bridge and shunt (0 and 255 often), power off and on, steps of 125 µs, of whole
    and odd fractions of PWM periods and of a plant millisecond, the rotor still, slow or at saturation
    speed either way, so that every branch runs: on, freewheeling, braking, zero crossings, discontinuous
    conduction, late commutation."""
    rnd = random.Random(seed)
    angle, velocity = rnd.uniform(-50.0, 50.0), 0.0
    out: list[tuple[str, tuple[object, ...]]] = []
    for _ in range(steps):
        if rnd.random() < 0.9:
            count = rnd.choice((0, 255, rnd.randrange(256), rnd.randrange(40)))
            shunt = None if rnd.random() < 0.7 else rnd.random() < 0.5
            out.append(("command", (count, rnd.random() < 0.5, angle + rnd.uniform(-0.05, 0.05),
                                    rnd.random() < 0.4, shunt)))
        if rnd.random() < 0.02:
            out.append(("power", (rnd.random() < 0.5,)))
        if rnd.random() < 0.1:
            velocity = rnd.choice((0.0, rnd.uniform(-20.0, 20.0), rnd.uniform(-260.0, 260.0)))
        dt = rnd.choice((125e-6, 125e-6, 125e-6, 64e-6, 1e-3, rnd.uniform(1e-7, 3e-4)))
        out.append(("advance", (dt, angle, velocity)))
        angle += velocity * dt
    return out


def play(amp: PwmAmplifier, steps: list[tuple[str, tuple[object, ...]]]) -> list[tuple[object, ...]]:
    states = []
    for what, args in steps:
        if what == "command":
            amp.command(*args)  # type: ignore[arg-type]
        elif what == "power":
            amp.power(*args)  # type: ignore[arg-type]
        else:
            states.append(state(amp, amp.advance(*args)))  # type: ignore[arg-type]
    return states


@needs_compiled
@pytest.mark.parametrize("connection", list(Connection))
@pytest.mark.parametrize("seed", range(6))
def test_the_compiled_loop_gives_the_python_loops_doubles_bit_for_bit(seed: int, connection: Connection) -> None:
    rnd = random.Random(1000 + seed)
    motor = MotorParams(inductance=79e-6 * rnd.choice((1.0, 2.0)))
    bus = BusParams(pwm_frequency=15_625.0 * rnd.choice((1.0, 5.0)))
    phase = rnd.random()
    compiled = PwmAmplifier(motor, bus, connection, pwm_phase=phase)
    pure = PwmAmplifier(motor, bus, connection, pwm_phase=phase, compiled=False)
    assert compiled.compiled and not pure.compiled
    steps = script(seed, 3000)
    got, want = play(compiled, steps), play(pure, steps)
    assert len(got) == len(want) > 2000
    first = next((k for k, (a, b) in enumerate(zip(got, want, strict=True)) if a != b), None)
    assert first is None, (first, got[first], want[first])  # type: ignore[index]
    # and the script did exercise the circuit: currents both ways, braking, the bus above and below nominal
    currents = [float.fromhex(s[1]) for s in want]  # type: ignore[arg-type]
    assert min(currents) < -1.0 and max(currents) > 1.0


def test_tracing_runs_the_python_loop_and_hil_pure_python_selects_it() -> None:
    traced, plain = PwmAmplifier(trace=True), PwmAmplifier()
    assert not traced.compiled and plain.compiled == COMPILED
    for amp in (traced, plain):
        amp.command(100, False, 0.1)
        amp.advance(125e-6, 0.1, 50.0)
    assert traced.current.hex() == plain.current.hex() and traced.trace is not None and len(traced.trace) > 3
    probe = "from hil.amplifier import PwmAmplifier; print(PwmAmplifier().compiled)"
    env = {k: v for k, v in os.environ.items() if k != "HIL_PURE_PYTHON"}
    runs = {flag: subprocess.run([sys.executable, "-c", probe], env=env | extra, capture_output=True, text=True,
                                 timeout=60, check=True).stdout.strip()
            for flag, extra in (("pure", {"HIL_PURE_PYTHON": "1"}), ("default", {}))}
    assert runs == {"pure": "False", "default": str(BUILT)}


@pytest.mark.skipif(not COMPILED, reason="hil.amplifier._rl is not built")
def test_the_compiled_loop_refuses_bad_arguments_with_an_error() -> None:
    native = amplifier_module._native
    with pytest.raises(TypeError):
        native.advance()
    good = [0.0, 0.0, (0, False, 0, False, False), (0, False, 0, False, False), 1e-4, 0.0, 0.0, True, True, 0.2, 4,
            0.75, 2e-4, 64e-6, 80.0, 255, 1e-12, None, 0.0]
    assert len(native.advance(*good)) == 7
    with pytest.raises(TypeError):
        native.advance(*good[:-2], [], 0.0)  # it does not trace
    with pytest.raises(ValueError):
        native.advance(*good[:2], (0, False, 6, False, False), *good[3:])  # no sector 6
    with pytest.raises(TypeError):
        native.advance(*good[:4], "1e-4", *good[5:])
