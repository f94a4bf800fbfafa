"""Seed 002's PWM power amplifier and three-phase brushless motor (docs/uniq.md).

Layer 2 (docs/architecture.md): it imports only hil.errors and the standard library.
"""

from hil.amplifier.amplifier import AmplifierError, Connection, PwmAmplifier, Sensed
from hil.amplifier.params import (
    CARD_SAMPLE_PERIOD,
    GEAR_RATIO,
    PWM_COUNTS,
    PWM_FREQUENCY,
    BusParams,
    MotorParams,
)

__all__ = [
    "CARD_SAMPLE_PERIOD",
    "GEAR_RATIO",
    "PWM_COUNTS",
    "PWM_FREQUENCY",
    "AmplifierError",
    "BusParams",
    "Connection",
    "MotorParams",
    "PwmAmplifier",
    "Sensed",
]
