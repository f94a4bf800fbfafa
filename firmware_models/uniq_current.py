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


class CurrentLoop:
    """PI on the sampled current plus back-EMF compensation; one :meth:`step` per 125 µs."""

    def __init__(self, params: CurrentLoopParams) -> None:
        self.p = params
        self._ki_t = params.ki * params.period
        self._adc_lsb = 2.0 * params.adc_range / (1 << ADC_BITS)
        self._code_max = (1 << (ADC_BITS - 1)) - 1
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
