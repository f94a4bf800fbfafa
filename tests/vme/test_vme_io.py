"""The VME cage's I/O program on a real UNIQ global memory: the card's side writes its sensor structure
(as hil uniq does), the cage reads it; the joint angle from the motor resolver and a revolution count
started from the output resolvers, through many motor revolutions each way."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from support import unique_name

from hil.amplifier import GEAR_RATIO
from hil.memory import GlobalMemory
from hil.memory.records import RecordWriter
from hil.uniq.params import RESOLVER_LSB
from hil.vme.modules import GlobalStorage, IoProgram

WORDS = 1 << 16
P = 1e-3


@pytest.fixture
def memory() -> Iterator[tuple[str, GlobalMemory]]:
    name = unique_name("vmeio")
    mem = GlobalMemory.create(name, axes=3, card_layout="uniq")
    try:
        yield name, mem
    finally:
        mem.close()
        mem.remove()


def store(writer: RecordWriter, q: float) -> None:
    """The card's words for joint angle ``q`` (as hil/uniq/card.py computes them)."""
    angle = q * GEAR_RATIO
    joint = ((angle / GEAR_RATIO) % (2 * math.pi)) / RESOLVER_LSB
    coarse = math.floor(joint)
    v, ix = writer.values, writer.index
    v[ix["motor_resolver"]] = math.floor((angle % (2 * math.pi)) / RESOLVER_LSB) % WORDS
    v[ix["coarse_resolver"]] = coarse % WORDS
    v[ix["fine_resolver"]] = math.floor((joint - coarse) * WORDS) % WORDS
    writer.store()


def test_the_joint_angle_follows_the_motor_through_its_revolutions(memory: tuple[str, GlobalMemory]) -> None:
    name, host = memory
    card = GlobalMemory.open(name, side="card", card=2)
    try:
        writer = RecordWriter(card.card(2).sensors)
        io, g = IoProgram(1, P), GlobalStorage(1)
        q0, w = -2.5, 1.5  # rad, rad/s at the joint: 150 rad/s at the motor, 0.15 rad (not a revolution) per ms
        worst = 0.0
        for k in range(4000):  # 4 s up through 95 motor revolutions, then back
            q = q0 + w * P * (k if k < 2000 else 4000 - k)
            store(writer, q)
            io.run(g, [host.card(2).sensors.read()])
            worst = max(worst, abs(g.q[0] - q))
            if 10 < k < 1990:
                assert g.w_raw[0] == pytest.approx(w, abs=0.01)
        assert worst < 2 * RESOLVER_LSB / GEAR_RATIO  # a motor resolver count at the joint
        assert g.w_filtered[0] == pytest.approx(-w, abs=0.01)  # the filter followed the reversal
    finally:
        card.close()
