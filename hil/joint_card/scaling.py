"""Units of one axis as the card and the host see them: encoder counts, speed-monitor volts, joint units.

The global memory carries positions in the drive's encoder counts (motor side, ``lines x 4`` per
motor revolution) and velocities in counts per second; the firmware models work in joint units
(rad, or m for the prismatic d3) on the output side of the gear. One :class:`AxisScale` converts
between them, and the card and the host must use the same one (both default to
:meth:`AxisScale.for_axis`, the seed 000 SCARA's gear of that axis and the drive's default
encoder and speed-monitor scale; docs/drive.md, docs/plant.md).

    q [joint unit] = ratio * phi [motor rad]          (the plant's convention: q = n * phi)
    counts         = phi / (2 pi) * counts_per_rev     (the drive floors it; the card reads integers)
    monitor [V]    = speed [rpm, motor] * monitor_v_per_rpm
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hil.errors import ConfigError

#: seed 000 Table 1 gear ratios of the SCARA's four axes (q = n * phi), as in hil.plant.scara
SCARA_RATIOS: tuple[float, ...] = (1 / 100, 1 / 80, 1 / 200, 1 / 75)
DEFAULT_COUNTS_PER_REV = 2048 * 4  # the drive's default encoder: 2048 lines, quadrature
DEFAULT_MONITOR_V_PER_RPM = 0.002  # the drive's default 0x2003: 10 V at 5000 rpm
RAD_S_PER_RPM = 2.0 * math.pi / 60.0
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1


@dataclass(frozen=True, slots=True)
class AxisScale:
    """Gear ratio and sensor scales of one axis."""

    ratio: float = SCARA_RATIOS[0]  # joint unit per motor rad
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV  # encoder counts per motor revolution
    monitor_v_per_rpm: float = DEFAULT_MONITOR_V_PER_RPM  # speed monitor volts per motor rpm
    #: encoder counts per joint unit (rad or m), derived once: the per-sample conversions divide by it
    counts_per_unit: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ratio) and self.ratio != 0.0):
            raise ConfigError(f"gear ratio must be finite and non-zero, got {self.ratio!r}")
        if self.counts_per_rev <= 0:
            raise ConfigError(f"counts per revolution must be positive, got {self.counts_per_rev!r}")
        if not (math.isfinite(self.monitor_v_per_rpm) and self.monitor_v_per_rpm > 0):
            raise ConfigError(f"speed monitor scale must be positive, got {self.monitor_v_per_rpm!r}")
        object.__setattr__(self, "counts_per_unit", self.counts_per_rev / (2.0 * math.pi * self.ratio))

    @classmethod
    def for_axis(cls, axis: int) -> AxisScale:
        """The default of axis N (1-based): the SCARA's gear for axes 1..4, a 1:1 gear beyond."""
        ratio = SCARA_RATIOS[axis - 1] if 1 <= axis <= len(SCARA_RATIOS) else 1.0
        return cls(ratio=ratio)

    def to_counts(self, q: float) -> int:
        """Joint position -> encoder counts (nearest), as the host writes setpoints."""
        return round(q * self.counts_per_unit)

    def from_counts(self, counts: int | float) -> float:
        """Encoder counts (or counts/s) -> joint units (or joint units/s)."""
        return counts / self.counts_per_unit

    def velocity_from_volts(self, volts: float) -> float:
        """Speed-monitor voltage -> joint velocity."""
        return volts / self.monitor_v_per_rpm * RAD_S_PER_RPM * self.ratio

    def velocity_to_counts(self, velocity: float) -> int:
        """Joint velocity -> counts/s (nearest, saturated to int32), as published in memory."""
        c = velocity * self.counts_per_unit
        if not math.isfinite(c):
            return 0
        counts = round(c)
        return INT32_MIN if counts < INT32_MIN else INT32_MAX if counts > INT32_MAX else counts
