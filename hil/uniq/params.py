"""One UNIQ axis's parameters as the system file and the command lines give them (docs/uniq.md).

The amplifier's motor and bus parameters (:class:`hil.amplifier.MotorParams`, :class:`BusParams`) are
overridden by ``KEY=VALUE`` (``--param``, the system file's ``[axis.amplifier]``); the card gets the same
ones, because its gains are derived from the motor it drives (as the component rig of tests/amplifier
derives them): the current loop's PI on the electrical pole and the back-EMF term, the voltage loop's
counts per dual-port word.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields, replace

from firmware_models.uniq_current import CurrentLoop, CurrentLoopParams
from firmware_models.uniq_voltage import RegenRoutine, VoltageLoop, VoltageLoopParams
from hil.amplifier import GEAR_RATIO, BusParams, MotorParams
from hil.errors import ConfigError
from hil.memory.addrmap import derive
from hil.memory.layout import DPRAM, SENSORS

_DPRAM = derive(DPRAM)
_SENSORS = derive(SENSORS)
TORQUE_LSB: float = _DPRAM.field("torque_command").meta.scale  # N*m per dual-port word
VELOCITY_LSB: float = _DPRAM.field("velocity_command").meta.scale  # rad/s per dual-port word
RESOLVER_LSB: float = _SENSORS.field("motor_resolver").meta.scale  # rad per resolver count
TEMPERATURE_LSB: float = _SENSORS.field("motor_temperature").meta.scale  # degC per sensor word
STRAIN_LSB: float = _SENSORS.field("strain_torque").meta.scale  # N*m per strain-gauge word
BUS_VOLTAGE_LSB: float = _SENSORS.field("bus_voltage").meta.scale  # V per sensor word
BUS_CURRENT_LSB: float = _SENSORS.field("bus_current").meta.scale  # A per sensor word

MOTOR_KEYS = tuple(f.name for f in fields(MotorParams))
BUS_KEYS = tuple(f.name for f in fields(BusParams))
#: what ``--param`` takes besides the motor's and the bus's fields: the card's current loop gain
CARD_KEYS = ("kp",)
KEYS = MOTOR_KEYS + BUS_KEYS + CARD_KEYS
DEFAULT_KP = 0.5  # V/A: below the one-sample-delay limit L/T (docs/uniq.md)
ADC_RANGE = 32.0  # A: the current A/D spans +-32 A (3x the 10 A limit, docs/uniq.md)
INTEGRAL_LIMIT = 80.0  # V: the current loop's integral is held within the bus voltage


@dataclass(frozen=True)
class AxisParams:
    motor: MotorParams
    bus: BusParams
    kp: float = DEFAULT_KP

    def current_loop(self) -> CurrentLoop:
        """§5.1's loop: zero on the pair's electrical pole (ki = kp R/L of the pair), back-EMF fed forward."""
        m = self.motor
        r, inductance = m.loop_resistance, 2.0 * m.inductance
        return CurrentLoop(CurrentLoopParams(
            kp=self.kp, ki=self.kp * r / inductance, integral_limit=INTEGRAL_LIMIT, ke=m.ke, kt=m.ke,
            gear=GEAR_RATIO, tau_limit=m.torque_limit * GEAR_RATIO, v_bus=self.bus.supply_voltage,
            adc_range=ADC_RANGE))

    def voltage_loop(self, routine: RegenRoutine) -> VoltageLoop:
        m = self.motor
        return VoltageLoop(VoltageLoopParams.from_motor(
            ke=m.ke, resistance_loop=m.loop_resistance, kt=m.ke, v_bus=self.bus.supply_voltage, gear=GEAR_RATIO,
            torque_lsb=TORQUE_LSB, velocity_lsb=VELOCITY_LSB, tau_limit=m.torque_limit * GEAR_RATIO,
            routine=routine))


def parse_param_items(items: Iterable[tuple[str, float]]) -> AxisParams:
    """The axis's parameters from (key, value) pairs; an unknown key or a bad value is a ConfigError."""
    motor: dict[str, float | int] = {}
    bus: dict[str, float] = {}
    kp = DEFAULT_KP
    for key, value in items:
        if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)):
            raise ConfigError(f"amplifier parameter {key} = {value!r}: must be a finite number")
        if key in MOTOR_KEYS:
            if key == "pole_pairs":
                if not float(value).is_integer():
                    raise ConfigError(f"amplifier parameter pole_pairs = {value!r}: must be an integer")
                motor[key] = int(value)
            else:
                motor[key] = float(value)
        elif key in BUS_KEYS:
            bus[key] = float(value)
        elif key == "kp":
            if not value > 0:
                raise ConfigError(f"amplifier parameter kp = {value!r}: must be > 0")
            kp = float(value)
        else:
            raise ConfigError(f"unknown amplifier parameter {key!r} (known: {', '.join(KEYS)})")
    return AxisParams(replace(MotorParams(), **motor), replace(BusParams(), **bus), kp)  # type: ignore[arg-type]


def parse_params(texts: Iterable[str] | None) -> AxisParams:
    """``KEY=VALUE`` texts (``--param``, repeatable)."""
    items: list[tuple[str, float]] = []
    for text in texts or ():
        key, sep, value = text.partition("=")
        if not sep:
            raise ConfigError(f"--param {text!r}: expected KEY=VALUE (keys: {', '.join(KEYS)})")
        try:
            number = float(value)
        except ValueError:
            raise ConfigError(f"--param {text!r}: {value!r} is not a number") from None
        items.append((key.strip(), number))
    return parse_param_items(items)
