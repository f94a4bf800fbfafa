"""RecordGroup: several records read as one (one CRC over the copies end to end) give exactly what each
record's own read gives, and refuse what it refuses."""

from __future__ import annotations

import random
import zlib

import pytest

from hil.memory import ConsistencyError, GlobalMemory, RecordView
from hil.memory.errors import MapError
from hil.memory.records import RecordGroup


def _views(mem: GlobalMemory) -> list[RecordView]:
    """What a card of a 4-axis memory reads each sample: every command block, the other cards' exchange."""
    return [mem.card(n).command for n in range(4)] + [mem.card(n).exchange for n in (1, 2, 3)]


def _write_some(host: GlobalMemory, cards: list[GlobalMemory], rng: random.Random) -> None:
    for n in range(4):
        host.card(n).command.write(setpoint_position=rng.randint(-2**31, 2**31 - 1),
                                   setpoint_velocity=rng.randint(-1000, 1000), feedforward=rng.randint(-2048, 2047))
        cards[n].card(n).exchange.write(sample_counter=rng.randint(0, 2**32 - 1), position=rng.randint(-5, 5),
                                        previous_velocity=rng.randint(-9, 9))


def test_a_group_reads_what_each_record_reads(mem_name: str) -> None:
    with GlobalMemory.create(mem_name, axes=4) as host:
        cards = [GlobalMemory.open(mem_name, side="card", card=n) for n in range(4)]
        try:
            views = _views(cards[0])
            group = RecordGroup(views)
            rng = random.Random(7)
            for _ in range(50):
                _write_some(host, cards, rng)
                values = group.read()
                assert values == tuple(v for view in views for v in view.read())
                for view, at in zip(views, group.offsets, strict=True):
                    assert values[at + view.spec.index["seq"]] == view.read().seq
                    assert values[at : at + len(view.read())] == tuple(view.read())
            assert group.read() is group.read()  # unchanged copies: the tuple accepted last time
        finally:
            for m in cards:
                m.close()


def test_the_residue_is_the_crc_of_whole_records_end_to_end(host: GlobalMemory) -> None:
    views = _views(host)
    host.card(2).command.write(setpoint_position=12345)
    group = RecordGroup(views)
    copies = b"".join(bytes(host.mapping[2 * v.address : 2 * v.address + v.spec.size]) for v in views)
    assert zlib.crc32(copies) == group.residue


def test_a_torn_record_is_refused_as_its_own_read_refuses_it(host: GlobalMemory) -> None:
    views = _views(host)
    group = RecordGroup(views)
    before = group.read()
    torn = host.card(2).command
    a = 2 * torn.address + 10  # one byte of its body changed behind the protocol's back
    host.mapping[a] ^= 0x5A
    assert not torn.written()
    with pytest.raises(ConsistencyError, match=r"card2\.command"):
        torn.read()
    with pytest.raises(ConsistencyError, match=r"card2\.command"):
        group.read()
    # two torn records whose damage is the same bytes: still refused
    host.mapping[2 * host.card(3).command.address + 10] ^= 0x5A
    with pytest.raises(ConsistencyError):
        group.read()
    host.mapping[a] ^= 0x5A  # card 2's repaired by hand, card 3's by a whole write
    host.card(3).command.overwrite(setpoint_position=1)
    after = group.read()
    assert after[: group.offsets[3]] == before[: group.offsets[3]]
    assert after[group.offsets[3] + host.card(3).command.spec.index["setpoint_position"]] == 1


def test_a_group_is_of_checksummed_records_of_one_memory(mem_name: str, host: GlobalMemory) -> None:
    with pytest.raises(MapError):
        RecordGroup([])
    with pytest.raises(MapError):
        RecordGroup([host.view("header")])
    with GlobalMemory.open(mem_name, side="card", card=0) as card, pytest.raises(MapError):
        RecordGroup([host.card(0).command, card.card(1).command])
