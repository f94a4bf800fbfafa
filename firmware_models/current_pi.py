"""Current PI with back-EMF compensation and the seed 002 PWM routines (seed 002 §5.1, §5.2, §7.2-7.3).

**Current control (mode 0, §5.1).** "Proportional and integral gain" on the current error, plus
"an additional term ... proportional to the motor velocity" that counters the back-EMF::

    e_k = i_cmd,k - i_k
    I_k = clamp(I_{k-1} + Ki T e_k, -i_limit, +i_limit)        (V)
    v_k = Kp e_k + I_k + Ke omega_k                              (V, the phase voltage asked for)

**PWM (§7.2).** "These signals can assume any value from 0 to 255, where zero corresponds to no
voltage and 255 corresponds to a duty cycle of 100 %"; the sign travels as a direction bit::

    pwm_k = min(255, floor(255 |v_k| / v_bus + 0.5)),   reverse = v_k < 0

and the voltage actually applied (``command``) is ``+-pwm_k / 255 * v_bus``. Regeneration is when
the commanded current opposes the velocity (``i_cmd * omega < 0``): the card switches the
regenerated power into the load resistors (§3.3), reported as ``regen`` in the diagnostics.

**Voltage control (mode 1, §5.2).** No current feedback: "the net PWM signal is simply the sum of
the velocity-dependent and torque-dependent terms"::

    counts = kv_pwm * omega_cmd + kt_pwm * i_cmd        (signed counts; i_cmd stands for the torque command)

The firmware of §7.3 then drops the PWM to zero in current regeneration (torque command opposing
the velocity command): "the PWM signal would drop down to zero whenever the controller board would
switch into regeneration mode". With ``regen_dropout = 1`` (the delivered firmware) this model does
the same and reports ``dropout``; with 0 it applies the sum unchanged (the "modest changes to the
PWM equations" the seed recommends).

**Superseded for seed 002 (issue 13).** The dropout above is a shortcut (the PWM zeroed on *any*
regeneration), not §7.3's mechanism, and the model drives no amplifier. The paper's routines are
:mod:`firmware_models.uniq_current` and :mod:`firmware_models.uniq_voltage` (seed and fixed
regeneration routines, in the card's integers), driving :mod:`hil.amplifier`; see docs/uniq.md.
This model stays as it is until the card process is wired to those (its tests pin the shortcut).

The loop runs at the seed's 8 kHz (period 125 us; the model accepts 62.5 us..1 ms). It drives the
PWM amplifier, not the D/A: ``uses_dac = False``, ``command_volts = 0``.
"""

from __future__ import annotations

import math
from typing import ClassVar

from firmware_models.base import FirmwareModel, ParamSpec, SampleInputs, SampleOutputs
from firmware_models.fixedpoint import FixedFormat

Q16 = FixedFormat.Q16_16
PWM_MAX = 255
CURRENT_LOOP_PERIOD = 1.0 / 8000.0  # seed 002 §5.1: currents sampled at 8.0 kHz
PWM_FREQUENCY = 15.63e3  # seed 002 §5.1 (the amplifier's carrier; the counts set its duty cycle)


class Mode:
    CURRENT = 0
    VOLTAGE = 1


class CurrentPiModel(FirmwareModel):
    name = "current_pi"
    version = 1
    description = "current PI with back-EMF compensation and the seed 002 PWM routines"
    source = "seed 002 §5.1, §5.2, §7.2, §7.3"
    parameters: ClassVar[tuple[ParamSpec, ...]] = (
        ParamSpec("mode", FixedFormat.INT16, 0, 1, "", "0 = current control, 1 = voltage control", 0),
        ParamSpec("kp", Q16, 0.0, 1000.0, "V/A", "proportional gain on the current error"),
        ParamSpec("ki", Q16, 0.0, 30000.0, "V/(A*s)", "integral gain on the current error"),
        ParamSpec("i_limit", Q16, 0.0, 1000.0, "V", "clamp of the integral term"),
        ParamSpec("ke", Q16, 0.0, 1000.0, "V/(rad/s)", "back-EMF compensation per rad/s of joint velocity"),
        ParamSpec("v_bus", Q16, 1.0, 1000.0, "V", "amplifier bus voltage (255 counts = 100 % duty)"),
        ParamSpec("kv_pwm", Q16, -1000.0, 1000.0, "counts/(rad/s)", "voltage mode: velocity term", 0.0),
        ParamSpec("kt_pwm", Q16, -1000.0, 1000.0, "counts/A", "voltage mode: torque term", 0.0),
        ParamSpec("regen_dropout", FixedFormat.INT16, 0, 1, "", "1 = the seed firmware's PWM dropout", 1),
    )
    cycles = 180  # of the 2,500 available at 8 kHz
    supports_bumpless = True
    uses_dac = False
    sample_period_range = (1.0 / 16000.0, 1e-3)
    default_sample_period = CURRENT_LOOP_PERIOD

    def _setup(self) -> None:
        p = self.p
        self._mode = int(p["mode"])
        self._kp = p["kp"]
        self._ki_t = p["ki"] * self.sample_period
        self._ilim = p["i_limit"]
        self._ke = p["ke"]
        self._vbus = p["v_bus"]
        self._kv = p["kv_pwm"]
        self._kt = p["kt_pwm"]
        self._dropout = p["regen_dropout"] != 0

    def _reset(self) -> None:
        self.integral = 0.0

    def _counts(self, v: float) -> tuple[int, bool]:
        """Signed volts -> (0..255 counts, saturated): round half up, saturate at 255."""
        c = math.floor(PWM_MAX * abs(v) / self._vbus + 0.5)
        return (PWM_MAX, True) if c > PWM_MAX else (c, False)

    def _step(self, inputs: SampleInputs) -> SampleOutputs:
        i_cmd = inputs.setpoint_current
        if self._mode == Mode.CURRENT:
            w = inputs.velocity
            e = i_cmd - inputs.current
            i = self.integral + self._ki_t * e
            ilim = self._ilim
            i = ilim if i > ilim else -ilim if i < -ilim else i
            self.integral = i
            v = self._kp * e + i + self._ke * w
            pwm, sat = self._counts(v)
            reverse = v < 0
            regen = i_cmd * w < 0
            diag = {"error": e, "integral": i, "regen": float(regen)}
        else:
            w_cmd = inputs.setpoint_velocity
            counts = self._kv * w_cmd + self._kt * i_cmd
            regen = i_cmd * w_cmd < 0
            dropout = regen and self._dropout
            c = 0 if dropout else math.floor(abs(counts) + 0.5)
            sat = c > PWM_MAX
            pwm = PWM_MAX if sat else c
            reverse = counts < 0
            diag = {"regen": float(regen), "dropout": float(dropout)}
        applied = (-pwm if reverse else pwm) * self._vbus / PWM_MAX
        return SampleOutputs(0.0, applied, sat, pwm=pwm, pwm_reverse=reverse and pwm != 0, diagnostics=diag)

    def _bumpless(self, inputs: SampleInputs, previous_command: float) -> None:
        if self._mode != Mode.CURRENT:
            return  # voltage mode has no state: the output is a function of the commands alone
        e = inputs.setpoint_current - inputs.current
        i = previous_command - self._kp * e - self._ke * inputs.velocity - self._ki_t * e
        self.integral = max(-self._ilim, min(self._ilim, i))

    def _state(self) -> dict[str, float]:
        return {"integral": self.integral}

    @classmethod
    def example_params(cls, sample_period: float | None = None) -> dict[str, float]:
        return {"mode": 0, "kp": 2.0, "ki": 800.0, "i_limit": 24.0, "ke": 0.9, "v_bus": 48.0,
                "kv_pwm": 4.0, "kt_pwm": 1.5, "regen_dropout": 1}
