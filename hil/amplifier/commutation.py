"""Six-step commutation of the UNIQ motor from its resolver angle (seed 002 §3.3, §7.1).

The card "handle[s] motor commutation ... based on the resolver signals" (§3.3). §7.1 speaks of "the
phase switching rate of 24 times per cycle": six-step (trapezoidal) commutation switches six times
per electrical cycle, so 24 switches per revolution means 4 pole pairs (see docs/uniq.md).

Back-EMF shape: each phase's EMF per unit speed is a trapezoid of the electrical angle ``x`` (flat
+1 on 30°..150°, ramp to -1 on 150°..210°, flat -1 on 210°..330°, ramp back on 330°..390°), phase B
lagging A by 120° and C by 240°. Sector ``s`` spans ``30° + 60° s .. 90° + 60° s``; in it the pair
``SECTOR_PAIRS[s] = (hi, lo)`` has both phases on their flat tops, so the line-to-line EMF of the
conducting pair is flat, ``2 * k_phase * omega`` (the torque constant of the pair is the same
``2 * k_phase``). A sector chosen from a stale angle puts one phase on its ramp and the pair's
factor (:func:`pair_factor`) drops: late commutation costs torque, as on the real motor.
"""

from __future__ import annotations

import math

PHASES = 3
SECTORS = 6  # six-step: six switching states per electrical cycle
TWO_PI = 2.0 * math.pi
_SECTOR_WIDTH = TWO_PI / SECTORS
_FLAT_START = math.pi / 6.0  # 30°: where sector 0 begins

#: (phase switched to the bus, phase switched to ground) in each sector; phases 0, 1, 2 = A, B, C.
SECTOR_PAIRS: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1))


def electrical_angle(motor_angle: float, pole_pairs: int, offset: float = 0.0) -> float:
    """Electrical angle (rad, 0..2π) of a motor (resolver) angle; ``offset`` is the resolver's
    mounting angle in electrical radians."""
    return (pole_pairs * motor_angle + offset) % TWO_PI


def sector(theta_e: float) -> int:
    """The commutation sector (0..5) whose pair has flat EMF at electrical angle ``theta_e``."""
    return int(((theta_e - _FLAT_START) % TWO_PI) // _SECTOR_WIDTH) % SECTORS


def phase_shape(x: float) -> float:
    """One phase's back-EMF per unit of ``k_phase * omega`` at electrical angle ``x``: -1..+1."""
    d = math.degrees(x % TWO_PI)
    if d < 30.0:
        return d / 30.0
    if d < 150.0:
        return 1.0
    if d < 210.0:
        return (180.0 - d) / 30.0
    if d < 330.0:
        return -1.0
    return (d - 360.0) / 30.0


def pair_factor(sec: int, theta_e: float) -> float:
    """Line-to-line EMF (and torque) factor of sector ``sec``'s pair at ``theta_e``, in units of
    ``k_phase``: 2 on the flat tops, less when the rotor has left the sector."""
    if (theta_e - _FLAT_START - sec * _SECTOR_WIDTH) % TWO_PI < _SECTOR_WIDTH:
        return 2.0  # inside its own sector: both phases on their flat tops (the usual case)
    hi, lo = SECTOR_PAIRS[sec]
    step = TWO_PI / PHASES
    return phase_shape(theta_e - hi * step) - phase_shape(theta_e - lo * step)
