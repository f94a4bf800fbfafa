"""The UNIQ motor's, PWM bridge's and bus's parameters, each with its source (docs/uniq.md).

From the paper (seed 002): the phase inductance 79 µH (§5.1), the PWM carrier 15.63 kHz (§5.1) and
its 0..255 counts, 255 = 100 % duty (§7.2), the 1:100 harmonic drive (§3.1), the saturation speed
200 rad/s (§7.1), 24 phase switches per revolution (§7.1), a torque limit of "about 400 N·m"
(§3.1, at the joint) and the 60 °C temperature rise (§3.1).

Reasoned so the paper's figures follow (each derivation is checked by tests/amplifier against the
emulated model, not against these lines):

* **carrier 15 625 Hz**: the N80C196KC's PWM unit at 16 MHz with its ÷2 prescaler has a period
  of 512 state times of 125 ns = 64 µs, i.e. 15.625 kHz, which the paper rounds to 15.63 kHz. The
  card's 8.0 kHz (125 µs) comes from the same crystal, so PWM and sampling are commensurate
  (125 µs = 1.953125 PWM periods; the pattern repeats every 64 samples = 8 ms).
* **bus 80 V**: §7.1's "single-phase excitation at 15.63 kHz and a 50 % duty cycle would produce
  peak-to-peak current swings of up to 16 A" is one 79 µH winding switched between the bus and
  zero: swing = (V/R) tanh(T/(4 L/R)) ≈ V T / (4 L), so V ≈ 16 A * 4 * 79 µH / 64 µs = 79 V.
* **back-EMF constant 0.4 V s/rad** (line to line, = torque constant 0.4 N·m/A of the conducting
  pair): the no-load speed at full duty is the saturation speed, 80 V / 200 rad/s.
* **phase resistance 0.376 Ω**: at zero velocity the maximum torque (4.0 N·m at the motor, 400 N·m
  at the joint, §3.1) is 10 A through the pair's 2 R; §7.2 says that takes "about 24" counts:
  2 R = (24/255) * 80 V / 10 A = 0.753 Ω.
* thermal: 3 K/W to the structure (60 °C rise, §3.1, at 20 W of copper loss, ~5 A continuous) and
  a 15 min time constant; bus: an 80 V supply behind 0.1 Ω and a diode (it cannot sink), 1 mF of
  bus capacitance, an 8 Ω shunt ("ceramic load resistors", §3.3) switched by the card.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from hil.errors import ConfigError

PWM_COUNTS = 255  #: 0..255, 255 = 100 % duty (seed 002 §7.2)
PWM_FREQUENCY = 15_625.0  #: Hz: 16 MHz / (2 * 512); the paper's "15.63 kHz" (§5.1)
CARD_SAMPLE_PERIOD = 1.0 / 8000.0  #: s: "the controller boards sample the current readings at 8.0 kHz" (§5.1)
GEAR_RATIO = 100.0  #: harmonic drive, motor angle / joint angle (§3.1 "1:100")


@dataclass(frozen=True, slots=True)
class MotorParams:
    """Three-phase brushless motor, wye, trapezoidal back-EMF; motor-side units."""

    inductance: float = 79e-6  # H per phase (§5.1)
    resistance: float = 0.3765  # Ω per phase (§7.2 reasoning, module docstring)
    ke: float = 0.4  # V s/rad line to line on the flat top = N·m/A of the conducting pair
    pole_pairs: int = 4  # 6 steps x 4 = "24 times per cycle" (§7.1)
    torque_limit: float = 4.0  # N·m at the motor (§3.1 "about 400 N·m" at the joint, 1:100)
    thermal_resistance: float = 3.0  # K/W, winding to ambient (§3.1 60 °C rise at ~20 W)
    thermal_time_constant: float = 900.0  # s
    ambient: float = 20.0  # °C

    def __post_init__(self) -> None:
        for name in ("inductance", "resistance", "ke", "torque_limit", "thermal_resistance",
                     "thermal_time_constant"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"motor {name} must be a positive number, got {value!r}")
        if self.pole_pairs < 1:
            raise ConfigError(f"motor pole_pairs must be >= 1, got {self.pole_pairs}")

    @property
    def k_phase(self) -> float:
        """Per-phase EMF constant (the trapezoid's height per rad/s)."""
        return 0.5 * self.ke

    @property
    def loop_resistance(self) -> float:
        """Two phases in series: the six-step current path."""
        return 2.0 * self.resistance

    @property
    def current_limit(self) -> float:
        return self.torque_limit / self.ke

    def scaled(self, inductance_factor: float) -> MotorParams:
        """The same motor with its inductance multiplied (the §7.1 what-if)."""
        return replace(self, inductance=self.inductance * inductance_factor)


@dataclass(frozen=True, slots=True)
class BusParams:
    """Supply, bus capacitor and regeneration shunt."""

    supply_voltage: float = 80.0  # V (§7.1 reasoning, module docstring)
    supply_resistance: float = 0.1  # Ω
    capacitance: float = 1e-3  # F
    shunt_resistance: float = 8.0  # Ω: the load resistors regeneration is dumped into (§3.3)
    pwm_frequency: float = PWM_FREQUENCY

    def __post_init__(self) -> None:
        for name in ("supply_voltage", "supply_resistance", "capacitance", "shunt_resistance", "pwm_frequency"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f"bus {name} must be a positive number, got {value!r}")

    @property
    def pwm_period(self) -> float:
        return 1.0 / self.pwm_frequency
