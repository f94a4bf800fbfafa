"""The inter-card exchange entry holds a card's last two samples, so a card that reads it at the instant
its owner writes it takes the owner's previous sample whether the write came first or not (docs/card.md)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from card_helpers import unique

from hil.joint_card.firmware_slot import FirmwareSlot
from hil.joint_card.inputs import InputBuilder
from hil.joint_card.reads import SampleReads
from hil.joint_card.scaling import AxisScale
from hil.joint_card.status import CardRecords, CardStats
from hil.memory import CardState, GlobalMemory, remove

T = 1e-3


@pytest.fixture
def memory() -> Iterator[tuple[GlobalMemory, GlobalMemory]]:
    """A 2-axis memory: (card 1's side, card 2's side)."""
    name = unique("xch")
    host = GlobalMemory.create(name, axes=2, sample_period=T)
    sides = [GlobalMemory.open(name, side="card", card=n) for n in (0, 1)]
    try:
        yield sides[0], sides[1]
    finally:
        for m in [*sides, host]:
            m.close()
        remove(name)


def joint2_seen_by_card1(card1: GlobalMemory, sync_index: int) -> tuple[float, float]:
    scales = [AxisScale.for_axis(1), AxisScale.for_axis(2)]
    reads = SampleReads(card1, 0, 1, CardStats())
    builder = InputBuilder(1, T, scales, reads)
    inputs = builder.build(0, reads.read(), 0, 0.0, sync_index)
    per_unit = scales[1].counts_per_unit
    return inputs.joint_positions[1] * per_unit, inputs.joint_velocities[1] * per_unit


def test_a_card_takes_the_previous_sample_whether_its_neighbour_wrote_this_one_or_not(
        memory: tuple[GlobalMemory, GlobalMemory]) -> None:
    card1, card2 = memory
    records = CardRecords(card2.card(1), FirmwareSlot(card_period=T))
    records.write_exchange(1, 9, 100, 10, int(CardState.RUNNING))  # card 2's sample at SYNC 9
    # card 1 at SYNC 10, before card 2 has published its sample of SYNC 10
    assert joint2_seen_by_card1(card1, 10) == pytest.approx((100, 10))
    records.write_exchange(2, 10, 200, 20, int(CardState.RUNNING))  # card 2's sample at SYNC 10
    # card 1 at SYNC 10, after it: the same values
    assert joint2_seen_by_card1(card1, 10) == pytest.approx((100, 10))
    # at SYNC 11 the sample of SYNC 10
    assert joint2_seen_by_card1(card1, 11) == pytest.approx((200, 20))
    entry = card1.card(1).exchange.read()
    assert (entry.sync_index, entry.position, entry.previous_position) == (10, 200, 100)


def test_the_sync_index_wraps_at_32_bits(memory: tuple[GlobalMemory, GlobalMemory]) -> None:
    card1, card2 = memory
    records = CardRecords(card2.card(1), FirmwareSlot(card_period=T))
    records.write_exchange(1, 2**32 + 5, 300, 30, int(CardState.RUNNING))
    assert card1.card(1).exchange.read().sync_index == 5
    assert joint2_seen_by_card1(card1, 5) != pytest.approx((300, 30))
