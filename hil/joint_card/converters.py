"""The joint card's 12-bit D/A and A/D converters, bit-exact (SYSTEM.md §4, seed 000 §4.4).

Both converters span -10 V..+10 V with 4096 codes, so one LSB is ``20 V / 4096 = 4.8828125 mV``
exactly (the seed prints 0.00488 V). The choices, fixed here and relied on by the drive:

**Coding: two's complement.** The signed code ``c`` is -2048..+2047 and the 12-bit word on the
wire is ``c & 0xFFF`` (0x800 = -2048 = -10 V, 0xFFF = -1, 0x000 = 0 V, 0x7FF = +2047). Two's
complement is what the C50 computes with, so the card stores the code without conversion.
:meth:`ConverterCode.offset_binary` gives the offset-binary word (``c + 2048``) for comparison.

**D/A transfer.** ``V(c) = c * LSB`` exactly: -10 V at -2048, 0 V at 0, +10 V - 1 LSB =
+9.9951171875 V at +2047 (the top rail is one LSB short of +10 V, as on every bipolar
two's complement converter). Asking for a voltage rounds to the nearest code, ties toward +inf
(``c = floor(V / LSB + 0.5)``), then saturates at -2048 / +2047.

**A/D transfer.** Mid-tread, the same rounding: ``c = floor(V / LSB + 0.5)`` saturated to
-2048..+2047. So code ``c`` covers the inputs ``[(c - 1/2) LSB, (c + 1/2) LSB)``; the code
transitions lie at half-LSB voltages; every input >= +9.99755859375 V reads +2047 and every input
< -9.99755859375 V reads -2048 (the saturation at both rails).

**A/D timing.** A conversion started at ``t`` takes 10 us; the input is sampled at ``t + 10 us``
and the code reflects the input then (SYSTEM.md §4). :meth:`AnalogToDigital.convert` takes the
input as a function of time; :meth:`AnalogToDigital.convert_samples` takes two samples
``(t0, v0), (t1, v1)`` of the input and interpolates linearly to the sampling instant (which must
lie within ``[t0, t1]``). The joint card calls :meth:`AnalogToDigital.quantise` with the monitor
voltage at the sampling instant: the drive's monitor output is a zero-order hold over the period.

**Faults** (:class:`ConverterFaults`, off by default): ``v' = v * (1 + gain_error) + offset +
noise``, with Gaussian noise of ``noise_rms`` volts from a seeded ``random.Random`` so faulty runs
are reproducible. For the A/D the fault acts on the input before quantisation; for the D/A on the
analog output after it (:meth:`DigitalToAnalog.output`).

**One declaration.** :data:`LSB` (volts per code), :data:`CODE_MIN` / :data:`CODE_MAX`, :data:`V_MIN` /
:data:`V_MAX` and :func:`volts_to_code` are the converters' scale for every reader: the drive's D/A
command object (:mod:`hil.servo_drive.objects`, :mod:`hil.servo_drive.node`), the memory layout and
the host. This module imports nothing from ``hil``, so any layer can read it.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable
from dataclasses import dataclass

BITS = 12
CODES = 1 << BITS  # 4096
CODE_MIN = -(CODES // 2)  # -2048
CODE_MAX = CODES // 2 - 1  # +2047
V_MIN = -10.0
V_MAX = 10.0
FULL_SCALE = V_MAX - V_MIN  # 20 V
LSB = FULL_SCALE / CODES  # 0.0048828125 V, exact in binary floating point
ADC_CONVERSION_TIME = 10e-6  # s: the input is sampled 10 us after the start of conversion
WORD_MASK = CODES - 1


def code_from_raw(raw: int) -> int:
    """The signed code of a 12-bit two's complement word (0..4095)."""
    if not 0 <= raw <= WORD_MASK:
        raise ValueError(f"raw word {raw} is not 12 bits")
    return raw - CODES if raw & 0x800 else raw


def volts_to_code(volts: float) -> tuple[int, bool]:
    """Nearest code (ties toward +inf) and whether it saturated; NaN reads as 0 V, flagged saturated."""
    if V_MIN - LSB < volts < V_MAX:  # (NaN is not)
        code = math.floor(volts / LSB + 0.5)
        if code > CODE_MAX:
            return CODE_MAX, True
        if code < CODE_MIN:
            return CODE_MIN, True
        return code, False
    if math.isnan(volts):
        return 0, True
    return (CODE_MAX, True) if volts >= V_MAX else (CODE_MIN, True)


@dataclass(frozen=True, slots=True)
class ConverterCode:
    """Raw, physical and named views of one converter code."""

    code: int  # signed, -2048..2047
    saturated: bool = False  # the requested value was beyond a rail

    def __post_init__(self) -> None:
        if not CODE_MIN <= self.code <= CODE_MAX:
            raise ValueError(f"code {self.code} outside {CODE_MIN}..{CODE_MAX}")

    @classmethod
    def from_raw(cls, raw: int) -> ConverterCode:
        return cls(code_from_raw(raw))

    @classmethod
    def from_volts(cls, volts: float) -> ConverterCode:
        code, sat = volts_to_code(volts)
        return cls(code, sat)

    @property
    def raw(self) -> int:
        """The 12-bit two's complement word."""
        return self.code & WORD_MASK

    @property
    def offset_binary(self) -> int:
        """The same code in offset binary (0 = -10 V, 2048 = 0 V, 4095 = +10 V - 1 LSB)."""
        return self.code - CODE_MIN

    @property
    def volts(self) -> float:
        return self.code * LSB

    @property
    def desc(self) -> str:
        if self.code == CODE_MIN:
            return "negative rail"
        if self.code == CODE_MAX:
            return "positive rail"
        if self.code == 0:
            return "zero"
        return f"{self.volts:+.6f} V"


@dataclass(frozen=True, slots=True)
class ConverterFaults:
    """Fault-test imperfections (all zero: an ideal converter)."""

    offset: float = 0.0  # V
    gain_error: float = 0.0  # fraction: 0.01 = 1 % gain error
    noise_rms: float = 0.0  # V, Gaussian
    seed: int | None = 0

    @property
    def ideal(self) -> bool:
        return self.offset == 0.0 and self.gain_error == 0.0 and self.noise_rms == 0.0


class _Faulty:
    def __init__(self, faults: ConverterFaults | None) -> None:
        self.faults = faults or ConverterFaults()
        self._rng = random.Random(self.faults.seed)
        self._ideal = self.faults.ideal

    def _apply(self, v: float) -> float:
        if self._ideal:
            return v
        f = self.faults
        v = v * (1.0 + f.gain_error) + f.offset
        if f.noise_rms:
            v += self._rng.gauss(0.0, f.noise_rms)
        return v


class DigitalToAnalog(_Faulty):
    """The card's 12-bit D/A: the drive's current command."""

    def __init__(self, faults: ConverterFaults | None = None) -> None:
        super().__init__(faults)
        self.code = 0  # the latched code (the per-sample path keeps a plain int)

    @property
    def last(self) -> ConverterCode:
        """The latched code."""
        return ConverterCode(self.code)

    def latch_volts(self, volts: float) -> tuple[int, bool]:
        """:meth:`write_volts` as (code, saturated), without the :class:`ConverterCode` (per sample)."""
        code, saturated = volts_to_code(volts)
        self.code = code
        return code, saturated

    def write_volts(self, volts: float) -> ConverterCode:
        """Latch the code nearest ``volts`` (saturating at the rails); returns it."""
        code, saturated = self.latch_volts(volts)
        return ConverterCode(code, saturated)

    def write_code(self, code: int) -> ConverterCode:
        """Latch a signed code (-2048..2047); ValueError outside."""
        latched = ConverterCode(code)
        self.code = latched.code
        return latched

    def write_raw(self, raw: int) -> ConverterCode:
        """Latch a 12-bit two's complement word."""
        latched = ConverterCode.from_raw(raw)
        self.code = latched.code
        return latched

    def output(self) -> float:
        """The analog output now, with the configured faults (ideal: ``last.volts`` exactly)."""
        return self._apply(self.code * LSB)


class AnalogToDigital(_Faulty):
    """The card's 12-bit A/D: the drive's speed monitor. 10 us conversion."""

    def __init__(self, faults: ConverterFaults | None = None) -> None:
        super().__init__(faults)
        self.code = 0  # the last conversion's code

    @property
    def last(self) -> ConverterCode:
        """The last conversion's code."""
        return ConverterCode(self.code)

    def convert_volts(self, volts: float) -> tuple[int, bool]:
        """:meth:`quantise` as (code, saturated), without the :class:`ConverterCode` (per sample)."""
        code, saturated = volts_to_code(volts if self._ideal else self._apply(volts))
        self.code = code
        return code, saturated

    def quantise(self, volts: float) -> ConverterCode:
        """Convert one input voltage (already at the sampling instant)."""
        code, saturated = self.convert_volts(volts)
        return ConverterCode(code, saturated)

    def convert(self, signal: Callable[[float], float], start: float) -> ConverterCode:
        """Start a conversion at ``start`` [s]: the code of ``signal(start + 10 us)``."""
        return self.quantise(signal(start + ADC_CONVERSION_TIME))

    def convert_samples(self, start: float, t0: float, v0: float, t1: float, v1: float) -> ConverterCode:
        """Start a conversion at ``start`` given the input at two instants: linear interpolation.

        The sampling instant ``start + 10 us`` must lie in ``[t0, t1]`` (ValueError otherwise); with
        ``t0 == t1`` the input is taken as constant ``v0``.
        """
        ts = start + ADC_CONVERSION_TIME
        if t1 < t0:
            raise ValueError("t1 must not precede t0")
        tol = 1e-12 * max(1.0, abs(ts))
        if not t0 - tol <= ts <= t1 + tol:
            raise ValueError(f"sampling instant {ts!r} s is outside the samples [{t0!r}, {t1!r}]")
        if t1 == t0:
            return self.quantise(v0)
        frac = min(1.0, max(0.0, (ts - t0) / (t1 - t0)))
        return self.quantise(v0 + (v1 - v0) * frac)
