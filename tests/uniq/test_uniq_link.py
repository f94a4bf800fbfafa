"""The card-amplifier link's frames on their own (hil.uniq.link): a sensed frame with any reading not finite
is refused, one with every reading finite (however large) is taken, bit for bit."""

from __future__ import annotations

import math
import sys

import pytest

from hil.uniq.link import SENSED_LAYOUT, Sensed, parse_sensed, sensed_frame

AXIS = 2
READINGS = 8  # the floats of the frame: angle, velocity, current, bus voltage and current, temperature, torque, mean


def frame(values: list[float]) -> Sensed | None:
    msg = sensed_frame(AXIS)
    SENSED_LAYOUT.pack_into(msg.data, 0, *values, 1)
    return parse_sensed(msg, AXIS)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(READINGS))
def test_a_sensed_frame_with_a_reading_not_finite_is_refused(field: int, bad: float) -> None:
    values = [1.0] * READINGS
    values[field] = bad
    assert frame(values) is None


def test_a_sensed_frame_of_finite_readings_is_taken_as_sent() -> None:
    big = sys.float_info.max  # finite: its sum with another overflows, 0 * it does not
    f32 = 3.4028234663852886e38  # the largest float32: the frame's other readings are floats
    values = [big, -big, f32, -f32, f32, -0.0, 5e-324, 1e-45]
    s = frame(values)
    assert s is not None and s.powered
    sent = list(SENSED_LAYOUT.unpack(SENSED_LAYOUT.pack(*values, 1)))[:READINGS]
    got = [s.angle, s.velocity, s.current, s.bus_voltage, s.bus_current, s.temperature, s.torque, s.mean_current]
    assert [x.hex() for x in got] == [x.hex() for x in sent]
