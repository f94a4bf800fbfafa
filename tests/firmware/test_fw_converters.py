"""The joint card's 12-bit D/A and A/D against the documented formula, code by code."""

from __future__ import annotations

import math
from fractions import Fraction

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hil.joint_card.converters import (
    ADC_CONVERSION_TIME,
    CODE_MAX,
    CODE_MIN,
    LSB,
    AnalogToDigital,
    ConverterCode,
    ConverterFaults,
    DigitalToAnalog,
)

LSB_EXACT = Fraction(20, 4096)


def signed(raw: int) -> int:
    """12-bit two's complement, written out independently of the module."""
    return raw - 4096 if raw >= 2048 else raw


def reference_code(volts: float) -> int:
    """The documented A/D transfer in exact rationals: floor(V / LSB + 1/2), clamped to -2048..2047."""
    c = math.floor(Fraction(volts) / LSB_EXACT + Fraction(1, 2))
    return max(-2048, min(2047, c))


def test_lsb_is_20_volts_over_4096() -> None:
    assert Fraction(LSB) == LSB_EXACT
    assert round(LSB, 5) == 0.00488  # the seed's printed value


def test_dac_every_code_against_the_formula() -> None:
    dac = DigitalToAnalog()
    seen = set()
    for raw in range(4096):
        out = dac.write_raw(raw)
        assert out.code == signed(raw)
        assert out.raw == raw
        assert Fraction(dac.output()) == signed(raw) * LSB_EXACT
        # offset binary view: 0 is -10 V, 4095 is +10 V - 1 LSB
        assert Fraction(-10) + out.offset_binary * LSB_EXACT == Fraction(out.volts)
        seen.add(out.volts)
    assert len(seen) == 4096
    assert min(seen) == -10.0
    assert Fraction(max(seen)) == 10 - LSB_EXACT


def test_dac_from_volts_rounds_to_nearest_ties_up_every_code() -> None:
    dac = DigitalToAnalog()
    for code in range(CODE_MIN, CODE_MAX + 1):
        centre = code * LSB
        assert dac.write_volts(centre).code == code
        assert dac.write_volts(centre + 0.49 * LSB).code == code
        assert dac.write_volts(centre - 0.49 * LSB).code == code
        tie = float((code + Fraction(1, 2)) * LSB_EXACT)  # exactly half an LSB above: rounds up
        assert dac.write_volts(tie).code == min(code + 1, CODE_MAX)


def test_adc_every_code_covers_its_half_open_interval() -> None:
    adc = AnalogToDigital()
    for code in range(CODE_MIN, CODE_MAX + 1):
        lower = float((code - Fraction(1, 2)) * LSB_EXACT)  # included
        upper = float((code + Fraction(1, 2)) * LSB_EXACT)  # excluded
        assert adc.quantise(code * LSB).code == code
        if code > CODE_MIN:
            assert adc.quantise(lower).code == code
            assert adc.quantise(math.nextafter(lower, -math.inf)).code == code - 1
        if code < CODE_MAX:
            assert adc.quantise(math.nextafter(upper, -math.inf)).code == code
            assert adc.quantise(upper).code == code + 1


def test_adc_dense_sweep_matches_the_exact_formula() -> None:
    adc = AnalogToDigital()
    n = 40_001
    for k in range(n):
        v = -10.5 + 21.0 * k / (n - 1)
        assert adc.quantise(v).code == reference_code(v), v


@given(st.floats(min_value=-50.0, max_value=50.0, allow_nan=False))
def test_adc_property(v: float) -> None:
    assert AnalogToDigital().quantise(v).code == reference_code(v)


@pytest.mark.parametrize("volts", [10.0, 9.99755859375, 10.5, 1e6, math.inf])
def test_positive_rail_saturates(volts: float) -> None:
    for conv in (AnalogToDigital().quantise(volts), DigitalToAnalog().write_volts(volts)):
        assert conv.code == CODE_MAX
        assert conv.saturated
        assert conv.desc == "positive rail"


@pytest.mark.parametrize("volts", [-10.0025, -10.5, -1e6, -math.inf])
def test_negative_rail_saturates(volts: float) -> None:
    for conv in (AnalogToDigital().quantise(volts), DigitalToAnalog().write_volts(volts)):
        assert conv.code == CODE_MIN
        assert conv.saturated
        assert conv.desc == "negative rail"


def test_minus_ten_volts_is_a_code_not_a_saturation() -> None:
    conv = AnalogToDigital().quantise(-10.0)
    assert conv.code == CODE_MIN and not conv.saturated
    inside = AnalogToDigital().quantise(9.99)
    assert not inside.saturated and inside.code == reference_code(9.99)


def test_views_of_one_code() -> None:
    c = ConverterCode.from_raw(0x800)
    assert (c.code, c.raw, c.offset_binary, c.volts) == (-2048, 0x800, 0, -10.0)
    z = ConverterCode(0)
    assert (z.raw, z.offset_binary, z.desc) == (0, 2048, "zero")
    m = ConverterCode(-1)
    assert m.raw == 0xFFF and m.offset_binary == 2047
    with pytest.raises(ValueError):
        ConverterCode(2048)
    with pytest.raises(ValueError):
        ConverterCode.from_raw(4096)


def test_adc_samples_ten_microseconds_after_start() -> None:
    calls: list[float] = []

    def speed_monitor(t: float) -> float:
        calls.append(t)
        return 5.0 if t >= 1.0 else 0.0  # a step at t = 1 s

    adc = AnalogToDigital()
    assert adc.convert(speed_monitor, 1.0 - ADC_CONVERSION_TIME).code == reference_code(5.0)
    assert calls == [1.0 - ADC_CONVERSION_TIME + ADC_CONVERSION_TIME]
    # started 11 us before the step: sampled 1 us before it
    assert adc.convert(speed_monitor, 1.0 - 11e-6).code == 0
    # started 5 us before the step: the code reflects the input 10 us later, after the step
    assert adc.convert(speed_monitor, 1.0 - 5e-6).code == reference_code(5.0)
    assert ADC_CONVERSION_TIME == 10e-6


def test_adc_interpolates_between_two_samples() -> None:
    adc = AnalogToDigital()
    t0, t1, v0, v1 = 0.0, 1e-3, -4.0, 6.0
    for start in (0.0, 0.2e-3, 0.5e-3, 0.99e-3):
        ts = start + 10e-6
        expected = v0 + (v1 - v0) * (ts - t0) / (t1 - t0)
        assert adc.convert_samples(start, t0, v0, t1, v1).code == reference_code(expected)
    with pytest.raises(ValueError):
        adc.convert_samples(t1, t0, v0, t1, v1)  # sampling instant t1 + 10 us is past the samples
    with pytest.raises(ValueError):
        adc.convert_samples(0.0, 1.0, v0, 0.0, v1)
    assert adc.convert_samples(1.0 - 10e-6, 1.0, 2.5, 1.0, 9.0).code == reference_code(2.5)


def test_offset_and_gain_error() -> None:
    adc = AnalogToDigital(ConverterFaults(offset=0.1, gain_error=0.02))
    for v in (-5.0, 0.0, 1.234, 7.5):
        assert adc.quantise(v).code == reference_code(v * 1.02 + 0.1)
    dac = DigitalToAnalog(ConverterFaults(offset=-0.05, gain_error=-0.01))
    dac.write_code(1000)
    assert dac.output() == pytest.approx(1000 * LSB * 0.99 - 0.05, abs=1e-12)


def test_noise_is_seeded_and_reproducible() -> None:
    def run(seed: int) -> list[int]:
        adc = AnalogToDigital(ConverterFaults(noise_rms=0.05, seed=seed))
        return [adc.quantise(1.0).code for _ in range(200)]

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a != c
    assert len(set(a)) > 5  # 0.05 V rms is about 10 LSB: the codes spread
    mean = sum(a) / len(a)
    assert abs(mean * LSB - 1.0) < 0.02
