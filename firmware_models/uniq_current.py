"""The UNIQ card's current control at 8.0 kHz (seed 002 §5.1, §7.2): PI plus the back-EMF term.

"The controller boards command the amplifiers to generate the required motor currents ... using
motor current feedback and a servo control algorithm with proportional and integral gain ... In
addition, the controller compensates for back-EMF effects by adding an additional term to the PWM
signals. This term is proportional to the motor velocity" (§5.1). Each 125 µs sample::

    i_cmd = clamp(tau_cmd, ±tau_limit) / (gear * kt)           (A, the conducting pair's current)
    i_k   = adc(current at the sampling instant)                 (10-bit A/D of the N80C196KC)
    e_k   = i_cmd - i_k
    I_k   = clamp(I_{k-1} + ki T e_k, ±integral_limit)           (V)
    v_k   = kp e_k + I_k + ke omega_motor                        (V asked of the bridge)
    motoring (v_k i_cmd >= 0):  pwm_k = min(255, floor(255 |v_k| / v_bus + 1/2)),  reverse = v_k < 0
    braking  (v_k i_cmd <  0):  pwm_k = 255 - min(255, floor(255 |v_k| / v_bus + 1/2))

Braking ("regen") is when the voltage asked for opposes the commanded current, i.e. the motor
delivers power: the card switches the bridge from torquing to braking and the regenerated power
into the load resistors (§3.3). (Not simply "torque opposes velocity": lowering a load slowly, the
back-EMF is smaller than the resistive drop and the bridge must still drive.) The braking bridge
shorts the pair for ``pwm/255`` of each period and returns the current to the bus for the rest, so
its mean voltage is ``(1 - pwm/255) v_bus``: the same ``|v_k|`` needs the complementary count.

The reading is one instant of a current that swings by several amperes within each 64 µs PWM
period, taken 1.953125 periods apart: it is undersampled, and the loop feeds that error back
(Fig. 4). A torque command above the motor limit is
clamped and reported (``torque_limit``, the fault of §3.3).

A plain module, not a registered :class:`~firmware_models.base.FirmwareModel`: the UNIQ card is an
N80C196KC, not the C50 whose cycle budget the base class accounts, and its output is a PWM count
and a shunt flag rather than a D/A voltage.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PWM_MAX = 255  # counts: 255 = 100 % duty (seed 002 §7.2)
ADC_BITS = 10  # the N80C196KC's A/D converter


@dataclass(frozen=True, slots=True)
class PwmCommand:
    """One sample's output to the amplifier, and what the card reports with it."""

    count: int  # 0..255
    reverse: bool
    regen: bool  # brake: the bridge regenerates and the load resistors take the power
    torque_limit: bool  # the torque command exceeded the motor limit (and was clamped)
    saturated: bool  # the PWM count was clamped at 255


@dataclass(frozen=True, slots=True)
class CurrentLoopParams:
    kp: float  # V/A
    ki: float  # V/(A s)
    integral_limit: float  # V
    ke: float  # V s/rad at the motor: the back-EMF term
    kt: float  # N·m/A at the motor
    gear: float  # joint torque / motor torque
    tau_limit: float  # N·m at the joint: the motor limit
    v_bus: float  # V: nominal bus, 255 counts = 100 % duty
    adc_range: float  # A: the current A/D spans ±adc_range
    period: float = 1.0 / 8000.0  # s (§5.1)

    def __post_init__(self) -> None:
        for name in ("kt", "gear", "tau_limit", "v_bus", "adc_range", "period"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"current loop {name} must be positive, got {value!r}")
        for name in ("kp", "ki", "integral_limit", "ke"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"current loop {name} must be >= 0, got {value!r}")


#: what :meth:`CurrentLoop.step_values` returns: :class:`PwmCommand`'s fields in its order, as a tuple
#: (count, reverse, regen, torque_limit, saturated)
PwmValues = tuple[int, bool, bool, bool, bool]


class CurrentLoop:
    """PI on the sampled current plus back-EMF compensation; one :meth:`step` per 125 µs."""

    def __init__(self, params: CurrentLoopParams) -> None:
        self.p = params
        self._ki_t = params.ki * params.period
        self._adc_lsb = 2.0 * params.adc_range / (1 << ADC_BITS)
        self._code_max = (1 << (ADC_BITS - 1)) - 1
        # the parameters step_values reads at 8 kHz, as plain attributes (no p.x lookup per sample)
        self._tau_limit = params.tau_limit
        self._amps_per_torque = params.gear * params.kt
        self._integral_limit = params.integral_limit
        self._kp, self._ke = params.kp, params.ke
        self._v_bus = params.v_bus
        self.integral = 0.0
        self.last_reading = 0.0

    def reset(self) -> None:
        self.integral = 0.0

    def adc(self, current: float) -> float:
        """The current as the card's A/D reads it: 10 bits over ±adc_range, saturating."""
        code = math.floor(current / self._adc_lsb + 0.5)
        code = max(-self._code_max - 1, min(self._code_max, code))
        return code * self._adc_lsb

    def step(self, torque_command: float, current: float, motor_velocity: float) -> PwmCommand:
        """``torque_command`` N·m at the joint; ``current`` A at the sampling instant; ``motor_velocity``
        rad/s at the motor (from the motor resolver)."""
        return PwmCommand(*self.step_values(torque_command, current, motor_velocity))

    def step_values(self, torque_command: float, current: float, motor_velocity: float) -> PwmValues:
        """:meth:`step`'s command as a plain tuple (the card's 8 kHz path: no object per sample).

        The clamps are ``max(lo, min(hi, x))`` written out as comparisons: the same value for every
        input (NaN included: ``min(hi, nan)`` is ``hi``), without two builtin calls each."""
        limit_tau = self._tau_limit
        limit = torque_command > limit_tau or torque_command < -limit_tau  # abs(tau) > limit, NaN: False
        tau = torque_command if torque_command < limit_tau else limit_tau
        if not tau > -limit_tau:
            tau = -limit_tau
        i_cmd = tau / self._amps_per_torque
        lsb = self._adc_lsb
        code = math.floor(current / lsb + 0.5)  # adc(): 10 bits over ±adc_range, saturating
        code_max = self._code_max
        if not code < code_max:
            code = code_max
        if not code > -code_max - 1:
            code = -code_max - 1
        reading = code * lsb
        self.last_reading = reading
        e = i_cmd - reading
        limit_i = self._integral_limit
        integral = self.integral + self._ki_t * e
        if not integral < limit_i:
            integral = limit_i
        if not integral > -limit_i:
            integral = -limit_i
        self.integral = integral
        v = self._kp * e + integral + self._ke * motor_velocity
        raw = math.floor(PWM_MAX * abs(v) / self._v_bus + 0.5)
        count = raw if raw < PWM_MAX else PWM_MAX
        if v * i_cmd < 0.0:
            return PWM_MAX - count, v < 0.0, True, limit, raw > PWM_MAX
        return count, v < 0.0 and count > 0, False, limit, raw > PWM_MAX
