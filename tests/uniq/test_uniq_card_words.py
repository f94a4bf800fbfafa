"""The UNIQ card's sample in one process, on a real global memory and a python-can virtual bus: the sensor
structure's words and the command frame are the first formulation's bit for bit (its ``_i16``/``_u16`` helpers
with max/min, each field written by its index), over readings that saturate every word, the amplifier lost
and back, and the very first samples before any reading came."""

from __future__ import annotations

import math
import random
from collections.abc import Iterator

import can
import pytest
from support import unique_name

from hil.amplifier import GEAR_RATIO
from hil.memory import GlobalMemory, UniqFault
from hil.uniq.card import AMP_LOST_PERIODS, TEMPERATURE_RISE_LIMIT, UNDERVOLTAGE_FRACTION, UniqCard
from hil.uniq.link import COMMAND_LAYOUT, CommandFlag, Sensed
from hil.uniq.params import (
    BUS_CURRENT_LSB,
    BUS_VOLTAGE_LSB,
    RESOLVER_LSB,
    STRAIN_LSB,
    TEMPERATURE_LSB,
    TORQUE_LSB,
    parse_params,
)

AXIS = 2
WORDS = 1 << 16
TWO_PI = 2.0 * math.pi


def i16(x: float) -> int:
    return max(-32768, min(32767, math.floor(x + 0.5)))


def u16(x: float) -> int:
    return max(0, min(65535, math.floor(x + 0.5)))


def reference_words(s: Sensed | None, before: tuple[int, ...]) -> tuple[int, ...]:
    """The seven sensor words as the first formulation computed them (``before``: the record's words then)."""
    angle = s.angle if s is not None else 0.0
    joint = ((angle / GEAR_RATIO) % TWO_PI) / RESOLVER_LSB
    coarse = math.floor(joint)
    words = [math.floor((angle % TWO_PI) / RESOLVER_LSB) % WORDS, coarse % WORDS,
             math.floor((joint - coarse) * WORDS) % WORDS, *before[3:7]]
    if s is not None:
        words[3:7] = [i16(s.temperature * (1.0 / TEMPERATURE_LSB)), i16(s.torque * GEAR_RATIO / STRAIN_LSB),
                      u16(s.bus_voltage * (1.0 / BUS_VOLTAGE_LSB)), i16(s.bus_current * (1.0 / BUS_CURRENT_LSB))]
    return tuple(words)


@pytest.fixture
def memory() -> Iterator[str]:
    name = unique_name("uqw")
    mem = GlobalMemory.create(name, axes=3, card_layout="uniq")
    try:
        yield name
    finally:
        mem.close()
        mem.remove()


def readings() -> Iterator[Sensed | None]:
    """None first (no reading yet), then readings that saturate each word both ways, then random ones
    with the amplifier missing now and then (longer than AMP_LOST_PERIODS once)."""
    yield None
    yield None
    big = 1e300
    for scale in (1.0, -1.0):
        yield Sensed(scale * 1e6, 0.0, 0.0, scale * big, scale * big, scale * big, scale * big, True)
        yield Sensed(scale * 12345.678, scale * 3.0, scale * 40.0, scale * 655.36, scale * 32.768,
                     scale * 3276.75, scale * 0.3276, scale > 0)
    yield Sensed(-0.0, -0.0, -0.0, 0.0049, -0.0005, -0.05, -0.0001, True)
    rng = random.Random(2026)
    for k in range(2000):
        if 500 <= k < 500 + AMP_LOST_PERIODS + 3 or rng.random() < 0.02:
            yield None
            continue
        yield Sensed(rng.uniform(-1e4, 1e4), rng.uniform(-400, 400), rng.uniform(-35, 35), rng.uniform(0, 100),
                     rng.uniform(-40, 40), rng.uniform(15, 110), rng.uniform(-2, 2), rng.random() < 0.95)


def test_the_cards_sensor_words_and_command_frames_are_its_first_formulations(memory: str) -> None:
    params = parse_params(None)
    host = GlobalMemory.open(memory, side="host")
    card_side = GlobalMemory.open(memory, side="card", card=AXIS - 1)
    channel = unique_name("uqwbus")
    try:
        with can.Bus(interface="virtual", channel=channel) as bus, \
                can.Bus(interface="virtual", channel=channel) as amp:
            card = UniqCard(bus, card_side, AXIS, params)
            sensors = host.card(AXIS - 1).sensors
            torque = round(150.0 / TORQUE_LSB)
            host.card(AXIS - 1).dpram.write(torque_command=torque)
            last: Sensed | None = None
            quiet = 0
            counter = sensors.read().sample_counter
            for n, s in enumerate(readings()):
                before = tuple(sensors.read())[1:]
                if n == 1000:
                    host.card(AXIS - 1).dpram.write(torque_command=-torque)
                cmd = card.sample(s)
                quiet = quiet + 1 if s is None else 0
                last = s if s is not None else last
                words = tuple(sensors.read())[1:]
                assert words[:7] == reference_words(last, before), (n, s)
                counter = (counter + 1) & 0xFFFFFFFF
                assert words[7:] == (int(card.faults), cmd.count, int(cmd.regen), counter), (n, s)
                off = (last is None or quiet >= AMP_LOST_PERIODS or not last.powered
                       or last.bus_voltage < UNDERVOLTAGE_FRACTION * params.bus.supply_voltage)
                hot = last is not None and last.temperature > params.motor.ambient + TEMPERATURE_RISE_LIMIT
                assert bool(card.faults & UniqFault.AMPLIFIER_OFF) == off and \
                    bool(card.faults & UniqFault.OVER_TEMPERATURE) == hot, (n, s)
                frame = amp.recv(timeout=1.0)
                assert frame is not None
                regen = CommandFlag.REGEN | CommandFlag.SHUNT
                flags = (CommandFlag.REVERSE if cmd.reverse else 0) | (regen if cmd.regen else 0)
                assert bytes(frame.data) == COMMAND_LAYOUT.pack(cmd.count, flags, words[0]), (n, s)
            assert card.stats.amp_missing > AMP_LOST_PERIODS
    finally:
        card_side.close()
        host.close()
