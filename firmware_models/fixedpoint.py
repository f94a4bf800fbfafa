"""The card's fixed point: parameter formats and Q15 arithmetic that saturates like the TMS320C50.

Two things live here.

**Formats** (:class:`FixedFormat`): how one parameter is stored in a download image and in the card's
data memory. A format has a word size (16 or 32 bits), a signedness and a number of fractional bits;
the physical value is ``raw / 2**frac_bits``. Encoding rounds to nearest with ties toward +infinity
(``floor(x * 2**f + 0.5)``, the same result as the C50's "add 0x8000 then take the high word"
rounding) and refuses a value whose raw word does not fit: parameters are never silently saturated
on the host.

**Q15 arithmetic** (:func:`q15_add`, :func:`q15_mul`, :class:`Accumulator`, ...): integer models of
what the C50 does with ``OVM = 1`` (overflow mode: the 32-bit accumulator saturates at
``0x7FFFFFFF`` / ``0x80000000`` instead of wrapping) and ``PM = 01`` (the product register is
shifted left by one on its way to the accumulator, so Q15 x Q15 lands as Q31). What is modelled:

* 16-bit data words are two's complement, -32768..32767 (-1.0 .. 1 - 2**-15 in Q15);
* ``ACC`` is 32 bits and saturates on every add/subtract (``ADD``, ``SUB``, ``APAC``, ``SPAC``);
* ``MPY`` makes the exact 32-bit product; with PM = 01 it is shifted left once. The only product
  that then overflows is -1 x -1 = 0x8000_0000: the shifted product is saturated to 0x7FFF_FFFF
  when it is accumulated, as OVM does;
* ``SACH`` stores the high word, with an optional left shift of 0..7 whose overflow saturates
  (the C50 itself would drop bits here; saturating is the documented choice of this model, and the
  firmware models never rely on the shift overflowing);
* rounding (``RND`` / adding 0x8000 before ``SACH``) is round-half-up.

Not modelled: the carry bit, the accumulator buffer ``ACCB``, the ``PM = 10/11`` shifts, the sign
extension mode ``SXM = 0``, and the 16x16 product of unsigned operands (``MPYU``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

INT16_MIN = -0x8000
INT16_MAX = 0x7FFF
INT32_MIN = -0x8000_0000
INT32_MAX = 0x7FFF_FFFF
Q15_ONE = 1 << 15


class FixedFormat(IntEnum):
    """The storage formats a parameter may declare; the value is the code written in the image."""

    Q15 = 1  # 16-bit signed, 15 fractional bits: -1 .. 1 - 2**-15
    Q8_8 = 2  # 16-bit signed, 8 fractional bits: -128 .. 127.996
    INT16 = 3  # 16-bit signed integer
    UINT16 = 4  # 16-bit unsigned integer
    Q16_16 = 5  # 32-bit signed, 16 fractional bits: -32768 .. 32767.99998
    Q8_24 = 6  # 32-bit signed, 24 fractional bits: -128 .. 127.99999994
    INT32 = 7  # 32-bit signed integer

    @property
    def spec(self) -> FormatSpec:
        return FORMAT_SPECS[self]

    @property
    def bits(self) -> int:
        return FORMAT_SPECS[self].bits

    @property
    def frac_bits(self) -> int:
        return FORMAT_SPECS[self].frac_bits

    @property
    def signed(self) -> bool:
        return FORMAT_SPECS[self].signed

    @property
    def raw_min(self) -> int:
        return FORMAT_SPECS[self].raw_min

    @property
    def raw_max(self) -> int:
        return FORMAT_SPECS[self].raw_max

    @property
    def resolution(self) -> float:
        """One LSB in physical units."""
        return 2.0 ** -FORMAT_SPECS[self].frac_bits

    @property
    def is_integer(self) -> bool:
        return FORMAT_SPECS[self].frac_bits == 0

    def fits(self, raw: int) -> bool:
        return self.raw_min <= raw <= self.raw_max

    def to_raw(self, value: float) -> int:
        """Quantise ``value``: round to nearest, ties toward +inf. Raises ValueError if it cannot fit."""
        if not math.isfinite(value):
            raise ValueError(f"{value!r} is not a finite number")
        raw = math.floor(value * (1 << self.frac_bits) + 0.5)
        if not self.fits(raw):
            raise ValueError(
                f"{value!r} does not fit {self.name} (raw {raw} outside {self.raw_min}..{self.raw_max})"
            )
        return raw

    def to_phys(self, raw: int) -> float:
        """The physical value of a raw word (exact: every raw word is a double)."""
        if not self.fits(raw):
            raise ValueError(f"raw {raw} outside {self.name} ({self.raw_min}..{self.raw_max})")
        return raw / (1 << self.frac_bits)

    def quantise(self, value: float) -> float:
        """The value the card will see after storing ``value`` in this format."""
        return self.to_phys(self.to_raw(value))


@dataclass(frozen=True, slots=True)
class FormatSpec:
    bits: int
    frac_bits: int
    signed: bool

    @property
    def raw_min(self) -> int:
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def raw_max(self) -> int:
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1


FORMAT_SPECS: dict[FixedFormat, FormatSpec] = {
    FixedFormat.Q15: FormatSpec(16, 15, True),
    FixedFormat.Q8_8: FormatSpec(16, 8, True),
    FixedFormat.INT16: FormatSpec(16, 0, True),
    FixedFormat.UINT16: FormatSpec(16, 0, False),
    FixedFormat.Q16_16: FormatSpec(32, 16, True),
    FixedFormat.Q8_24: FormatSpec(32, 24, True),
    FixedFormat.INT32: FormatSpec(32, 0, True),
}


# --- Q15 arithmetic on 16-bit words ---------------------------------------------------------------


def sat16(x: int) -> int:
    """Saturate an integer to a 16-bit two's complement word."""
    return INT16_MAX if x > INT16_MAX else INT16_MIN if x < INT16_MIN else x


def sat32(x: int) -> int:
    """Saturate an integer to the 32-bit accumulator (OVM = 1)."""
    return INT32_MAX if x > INT32_MAX else INT32_MIN if x < INT32_MIN else x


def _check16(*words: int) -> None:
    for w in words:
        if not INT16_MIN <= w <= INT16_MAX:
            raise ValueError(f"{w} is not a 16-bit signed word")


def to_q15(x: float) -> int:
    """A real number as a Q15 word, rounded half-up and saturated (1.0 becomes 0x7FFF)."""
    if math.isnan(x):
        raise ValueError("NaN has no Q15 value")
    if x >= 1.0:
        return INT16_MAX
    if x <= -1.0:
        return INT16_MIN
    return sat16(math.floor(x * Q15_ONE + 0.5))


def from_q15(w: int) -> float:
    _check16(w)
    return w / Q15_ONE


def q15_add(a: int, b: int) -> int:
    """a + b, saturated (ADD with OVM = 1, then SACH)."""
    _check16(a, b)
    return sat16(a + b)


def q15_sub(a: int, b: int) -> int:
    """a - b, saturated."""
    _check16(a, b)
    return sat16(a - b)


def q15_neg(a: int) -> int:
    """-a, saturated (-(-1.0) is 0x7FFF, as NEG with OVM = 1)."""
    _check16(a)
    return sat16(-a)


def q15_mul(a: int, b: int) -> int:
    """a x b in Q15, rounded half-up, saturated: MPY; PM = 01; APAC into ACC preloaded with 0x8000; SACH.

    The only saturating case is -1 x -1, which gives 0x7FFF.
    """
    _check16(a, b)
    acc = sat32((a * b) << 1)  # PREG << 1 (PM = 01) accumulated with OVM = 1
    acc = sat32(acc + 0x8000)  # rounding constant
    return acc >> 16  # SACH: the high word (arithmetic shift keeps the sign)


def q15_mul_trunc(a: int, b: int) -> int:
    """a x b in Q15 without rounding (the high word of the shifted product), saturated."""
    _check16(a, b)
    return sat32((a * b) << 1) >> 16


def q15_shl(a: int, n: int) -> int:
    """Left shift by n (0..15), saturated (as an accumulator shift with OVM = 1 then SACH)."""
    _check16(a)
    if not 0 <= n <= 15:
        raise ValueError("shift must be 0..15")
    return sat16(a << n)


def q15_shr(a: int, n: int) -> int:
    """Arithmetic right shift by n (0..15): rounds toward -inf, as the C50 with SXM = 1."""
    _check16(a)
    if not 0 <= n <= 15:
        raise ValueError("shift must be 0..15")
    return a >> n


class Accumulator:
    """The C50's 32-bit accumulator with OVM = 1 and PM = 01.

    >>> acc = Accumulator()
    >>> acc.mac(0x4000, 0x4000)  # 0.5 * 0.5 = 0.25 in Q31
    >>> acc.high_rounded()
    8192
    """

    __slots__ = ("value",)

    def __init__(self, value: int = 0) -> None:
        self.value = sat32(value)

    def load(self, word: int, shift: int = 0) -> None:
        """LACC word, shift (0..16): the sign-extended word shifted left."""
        _check16(word)
        if not 0 <= shift <= 16:
            raise ValueError("load shift must be 0..16")
        self.value = sat32(word << shift)

    def add(self, word: int, shift: int = 0) -> None:
        """ADD word, shift: saturating."""
        _check16(word)
        if not 0 <= shift <= 16:
            raise ValueError("add shift must be 0..16")
        self.value = sat32(self.value + (word << shift))

    def sub(self, word: int, shift: int = 0) -> None:
        """SUB word, shift: saturating."""
        _check16(word)
        if not 0 <= shift <= 16:
            raise ValueError("sub shift must be 0..16")
        self.value = sat32(self.value - (word << shift))

    def mac(self, a: int, b: int) -> None:
        """MPY a, b then APAC: add the PM-shifted product, saturating."""
        _check16(a, b)
        self.value = sat32(self.value + sat32((a * b) << 1))

    def msc(self, a: int, b: int) -> None:
        """MPY a, b then SPAC: subtract the PM-shifted product, saturating."""
        _check16(a, b)
        self.value = sat32(self.value - sat32((a * b) << 1))

    def high(self, shift: int = 0) -> int:
        """SACH with a left shift of 0..7; overflow of the shift saturates (see the module docs)."""
        if not 0 <= shift <= 7:
            raise ValueError("SACH shift must be 0..7")
        return sat16((self.value << shift) >> 16)

    def high_rounded(self, shift: int = 0) -> int:
        """Round half-up (add 0x8000, saturating) then SACH."""
        if not 0 <= shift <= 7:
            raise ValueError("SACH shift must be 0..7")
        return sat16((sat32(self.value + (0x8000 >> shift)) << shift) >> 16)

    def low(self) -> int:
        """SACL: the low word as a signed 16-bit value."""
        low = self.value & 0xFFFF
        return low - 0x10000 if low & 0x8000 else low
