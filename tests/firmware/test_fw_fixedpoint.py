"""Q15 arithmetic saturating like the C50, and the parameter storage formats."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
from hypothesis import given
from hypothesis import strategies as st

from firmware_models.fixedpoint import (
    INT32_MAX,
    INT32_MIN,
    Accumulator,
    FixedFormat,
    from_q15,
    q15_add,
    q15_mul,
    q15_mul_trunc,
    q15_neg,
    q15_shl,
    q15_shr,
    q15_sub,
    to_q15,
)

words = st.integers(min_value=-32768, max_value=32767)


def clamp16(x: int) -> int:
    return max(-32768, min(32767, x))


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        (0x7FFF, 1, 0x7FFF),
        (0x7FFF, 0x7FFF, 0x7FFF),
        (-0x8000, -1, -0x8000),
        (-0x8000, -0x8000, -0x8000),
        (0x4000, 0x3FFF, 0x7FFF),
        (0x4000, 0x4000, 0x7FFF),
        (100, -200, -100),
    ],
)
def test_add_saturates(a: int, b: int, expected: int) -> None:
    assert q15_add(a, b) == expected


def test_sub_and_neg_saturate() -> None:
    assert q15_sub(-0x8000, 1) == -0x8000
    assert q15_sub(0x7FFF, -1) == 0x7FFF
    assert q15_neg(-0x8000) == 0x7FFF
    assert q15_neg(0x7FFF) == -0x7FFF


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        (-0x8000, -0x8000, 0x7FFF),  # -1 x -1 = +1 does not fit: saturates
        (0x4000, 0x4000, 0x2000),  # 0.5 x 0.5 = 0.25
        (-0x8000, 0x4000, -0x4000),  # -1 x 0.5
        (0x7FFF, 0x7FFF, 0x7FFE),  # (1 - 2^-15)^2 rounds to 0x7FFE
        (1, 0x4000, 1),  # 2^-15 x 0.5 = half an LSB: rounds up
        (-1, 0x4000, 0),  # -half an LSB: rounds up to 0
        (3, 0x4000, 2),  # 1.5 LSB rounds up to 2
    ],
)
def test_mul_rounds_and_saturates(a: int, b: int, expected: int) -> None:
    assert q15_mul(a, b) == expected


@given(words, words)
def test_mul_matches_exact_rational(a: int, b: int) -> None:
    exact = Fraction(a * b, 1 << 15)
    assert q15_mul(a, b) == clamp16(math.floor(exact + Fraction(1, 2)))
    assert q15_mul_trunc(a, b) == clamp16(math.floor(exact))


@given(words, words)
def test_add_matches_clamped_sum(a: int, b: int) -> None:
    assert q15_add(a, b) == clamp16(a + b)
    assert q15_sub(a, b) == clamp16(a - b)


def test_shifts() -> None:
    assert q15_shl(0x2000, 2) == 0x7FFF  # 0x8000 overflows: saturates
    assert q15_shl(-0x2000, 2) == -0x8000
    assert q15_shl(-0x2001, 2) == -0x8000
    assert q15_shl(0x1000, 2) == 0x4000
    assert q15_shr(-1, 4) == -1  # arithmetic: toward -inf
    assert q15_shr(-16, 4) == -1
    assert q15_shr(0x7FFF, 15) == 0
    with pytest.raises(ValueError):
        q15_shl(1, 16)


def test_accumulator_saturates_at_32_bits() -> None:
    acc = Accumulator()
    for _ in range(3):
        acc.mac(0x7FFF, 0x7FFF)  # ~ +1.0 in Q31 each time
    assert acc.value == INT32_MAX
    assert acc.high() == 0x7FFF
    acc.load(0)
    for _ in range(3):
        acc.msc(0x7FFF, 0x7FFF)
    assert acc.value == INT32_MIN
    assert acc.high() == -0x8000
    acc.load(0)
    acc.mac(-0x8000, -0x8000)  # PM-shifted product 0x8000_0000 saturates to 0x7FFF_FFFF
    assert acc.value == INT32_MAX


def test_accumulator_mac_then_round_equals_q15_mul() -> None:
    acc = Accumulator()
    acc.mac(0x4000, 0x4000)
    assert acc.high_rounded() == 8192
    for a, b in [(12345, -23456), (-32768, 32767), (1, 1), (-7, 30000)]:
        acc.load(0)
        acc.mac(a, b)
        assert acc.high_rounded() == q15_mul(a, b)


def test_accumulator_add_with_shift_and_low_word() -> None:
    acc = Accumulator()
    acc.load(0x7FFF, 16)
    acc.add(0x7FFF, 16)
    assert acc.value == INT32_MAX
    acc.load(-2)
    assert acc.low() == -2
    acc.add(1)
    assert acc.value == -1
    acc.load(0x4000, 1)
    assert acc.high(1) == 1  # (0x8000 << 1) >> 16
    acc.load(0x7FFF, 16)
    assert acc.high(1) == 0x7FFF  # the shifted high word overflows: saturates


def test_q15_conversions() -> None:
    assert to_q15(1.0) == 0x7FFF
    assert to_q15(-1.0) == -0x8000
    assert to_q15(0.5) == 0x4000
    assert to_q15(-0.5) == -0x4000
    assert to_q15(2.0**-16) == 1  # half an LSB rounds up
    assert from_q15(-0x8000) == -1.0


@pytest.mark.parametrize("fmt", list(FixedFormat))
def test_formats_round_trip_and_limits(fmt: FixedFormat) -> None:
    scale = 1 << fmt.frac_bits
    bits = 16 if fmt in (FixedFormat.Q15, FixedFormat.Q8_8, FixedFormat.INT16, FixedFormat.UINT16) else 32
    assert fmt.bits == bits
    for raw in (fmt.raw_min, fmt.raw_max, 0, 1, fmt.raw_max // 3):
        assert fmt.to_raw(fmt.to_phys(raw)) == raw
        assert fmt.to_phys(raw) == raw / scale
    with pytest.raises(ValueError):
        fmt.to_raw((fmt.raw_max + 1) / scale)
    with pytest.raises(ValueError):
        fmt.to_raw((fmt.raw_min - 1) / scale)
    with pytest.raises(ValueError):
        fmt.to_raw(math.nan)
    assert fmt.to_raw(0.5 / scale) == 1  # ties toward +inf
    if fmt.signed:
        assert fmt.to_raw(-0.5 / scale) == 0
        assert fmt.raw_min == -(1 << (bits - 1))
    else:
        assert fmt.raw_min == 0 and fmt.raw_max == (1 << bits) - 1


@given(st.sampled_from(list(FixedFormat)), st.floats(min_value=-200.0, max_value=200.0))
def test_quantise_is_nearest(fmt: FixedFormat, x: float) -> None:
    try:
        q = fmt.quantise(x)
    except ValueError:
        assert not fmt.raw_min / (1 << fmt.frac_bits) <= x <= fmt.raw_max / (1 << fmt.frac_bits)
        return
    assert abs(Fraction(q) - Fraction(x)) <= Fraction(1, 2 << fmt.frac_bits)
