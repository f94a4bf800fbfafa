"""The UNIQ card's loops on plain numbers (``step_values``, the 8 kHz path) give the commands of their first
formulation bit for bit: its clamps written with max/min, its A/D a method, its command a dataclass.

The reference below is that first formulation, kept here as the oracle; the inputs sweep the clamps' edges
(the limits exactly, -0.0, NaN and infinite torque commands, currents beyond the A/D's range, the PWM
count's saturation) over sequences long enough for the integral to wind up against its limit."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from firmware_models.uniq_current import PWM_MAX, CurrentLoop, CurrentLoopParams, PwmCommand
from firmware_models.uniq_voltage import RegenRoutine, VoltageLoop, VoltageLoopParams


class ReferenceCurrentLoop:
    """firmware_models.uniq_current.CurrentLoop.step before the 8 kHz rewrite."""

    def __init__(self, p: CurrentLoopParams) -> None:
        self.p = p
        self._ki_t = p.ki * p.period
        self._adc_lsb = 2.0 * p.adc_range / (1 << 10)
        self._code_max = (1 << 9) - 1
        self.integral = 0.0
        self.last_reading = 0.0

    def adc(self, current: float) -> float:
        code = math.floor(current / self._adc_lsb + 0.5)
        code = max(-self._code_max - 1, min(self._code_max, code))
        return code * self._adc_lsb

    def step(self, torque_command: float, current: float, motor_velocity: float) -> PwmCommand:
        p = self.p
        limit = abs(torque_command) > p.tau_limit
        tau = max(-p.tau_limit, min(p.tau_limit, torque_command))
        i_cmd = tau / (p.gear * p.kt)
        reading = self.adc(current)
        self.last_reading = reading
        e = i_cmd - reading
        integral = max(-p.integral_limit, min(p.integral_limit, self.integral + self._ki_t * e))
        self.integral = integral
        v = p.kp * e + integral + p.ke * motor_velocity
        raw = math.floor(PWM_MAX * abs(v) / p.v_bus + 0.5)
        count = min(PWM_MAX, raw)
        if v * i_cmd < 0.0:
            return PwmCommand(PWM_MAX - count, v < 0.0, True, limit, raw > PWM_MAX)
        return PwmCommand(count, v < 0.0 and count > 0, False, limit, raw > PWM_MAX)


def params(**overrides: float) -> CurrentLoopParams:
    values = {"kp": 0.5, "ki": 0.5 * 1.7 / 316e-6, "integral_limit": 80.0, "ke": 0.19, "kt": 0.19, "gear": 100.0,
              "tau_limit": 190.0, "v_bus": 80.0, "adc_range": 32.0}
    values.update(overrides)
    return CurrentLoopParams(**values)


def outcome(step: object, *args: float) -> tuple[object, ...]:
    try:
        cmd = step(*args)  # type: ignore[operator]
    except (ValueError, OverflowError) as exc:  # math.floor of NaN or an infinity: the same error either way
        return ("raised", type(exc))
    return (cmd,)


def bits(x: float) -> str:
    return x.hex() if math.isfinite(x) else repr(x)


TORQUES = [0.0, -0.0, 1e-300, 50.0, -50.0, 190.0, -190.0, math.nextafter(190.0, 1e9), 1e6, -1e6,
           math.inf, -math.inf, math.nan]
CURRENTS = [0.0, -0.0, 0.03, -0.03, 31.9, 32.0, -32.0, 40.0, -40.0, 1e300, math.inf, math.nan]
VELOCITIES = [0.0, -0.0, 3.0, -3.0, 400.0, -400.0, 1e5]


@pytest.mark.parametrize("integral_limit", [80.0, 0.0])
def test_the_current_loops_plain_step_gives_the_first_formulations_commands(integral_limit: float) -> None:
    p = params(integral_limit=integral_limit)
    new, ref = CurrentLoop(p), ReferenceCurrentLoop(p)
    rng = random.Random(20261218)
    cases = list(itertools.product(TORQUES, CURRENTS, VELOCITIES))
    cases += [(rng.uniform(-300, 300), rng.uniform(-40, 40), rng.uniform(-500, 500)) for _ in range(3000)]
    for case in cases:
        got, want = outcome(new.step, *case), outcome(ref.step, *case)
        assert got == want, case
        assert bits(new.integral) == bits(ref.integral) and bits(new.last_reading) == bits(ref.last_reading), case
        if got[0] != "raised":  # a second step on both, the plain one on the new loop
            cmd = ref.step(*case)
            assert new.step_values(*case) == (cmd.count, cmd.reverse, cmd.regen, cmd.torque_limit, cmd.saturated)
            assert bits(new.integral) == bits(ref.integral), case


@pytest.mark.parametrize("routine", list(RegenRoutine))
def test_the_voltage_loops_plain_step_is_its_command(routine: RegenRoutine) -> None:
    loop = VoltageLoop(VoltageLoopParams.from_motor(ke=0.19, resistance_loop=1.7, kt=0.19, v_bus=80.0, gear=100.0,
                                                    torque_lsb=0.01, velocity_lsb=0.001, tau_limit=190.0,
                                                    routine=routine))
    for tau, w in itertools.product(range(-25000, 25001, 997), (-30000, -2000, -1, 1, 7, 2000, 30000)):
        cmd = loop.step(tau, w)
        assert loop.step_values(tau, w) == (cmd.count, cmd.reverse, cmd.regen, cmd.torque_limit, cmd.saturated)
