"""The receive path's can.Message: the compiled builder (hil._native.message) makes the same object as
the pure-Python one (hil.bus.wire.decode_frame) for every flag combination."""

from __future__ import annotations

import itertools
import os
import sys

import can
import pytest

from hil.bus import ring, shm, wire
from hil.bus.shared_bus import SharedBus


@pytest.mark.skipif(ring._make_message is None, reason="hil._native is not built here (the pure-Python path)")
def test_the_compiled_message_is_decode_frames_message() -> None:
    assert ring._make_message is not None
    for flags, (dlc, data), channel in itertools.product(range(128), [(0, b""), (3, b"abc"), (15, bytes(64))],
                                                          [None, "scara", "scara/mech"]):
        ours = ring._make_message(1_234_567_891, 0x1ABCDEF0, flags, dlc, data, channel)
        theirs = wire.decode_frame(flags, dlc, 0x1ABCDEF0, 1_234_567_891, data, channel)
        assert type(ours) is can.Message
        for name in wire.MESSAGE_SLOTS:
            assert getattr(ours, name) == getattr(theirs, name), (flags, name)
            assert type(getattr(ours, name)) is type(getattr(theirs, name)), (flags, name)
        assert ours.equals(theirs)
    msg = ring._make_message(0, 0x123, 0, 8, b"12345678", None)
    assert sys.getrefcount(msg) == 2  # the builder keeps no reference of its own
    with pytest.raises(TypeError):
        ring._make_message(0, 0x123, 0, 8, bytearray(b"x"), None)  # data comes from a ring record: bytes


@pytest.mark.skipif(ring._record_message is None, reason="hil._native is not built here (the pure-Python path)")
def test_the_compiled_record_message_is_the_ring_ports_message() -> None:
    """hil._native.record_message(channels, record) builds what RingPort.message's Python body does: the
    record's data cut to its length (a pure-Python record carries all 64 bytes), the channel looked up."""
    assert ring._record_message is not None
    channels = {0: "scara", 3: "scara/mech"}
    records = [(t, 7, arb, flags, dlc, gseg, 2, length, data)
               for t, arb, flags in ((0, 0x080, 0), (1_234_567_891, 0x1ABCDEF0, 0x81), (2**62, 0x7FF, 0x7F))
               for dlc, length, data in ((0, 0, b""), (3, 3, b"abc"), (8, 5, bytes(range(64))), (15, 64, bytes(64)))
               for gseg in (0, 3, 9)]
    for rec in records:
        ours = ring._record_message(channels, rec)
        theirs = ring.RingPort.message(type("Port", (), {"segment_names": channels})(), rec)  # type: ignore[arg-type]
        for name in wire.MESSAGE_SLOTS:
            assert getattr(ours, name) == getattr(theirs, name), (rec, name)
            assert type(getattr(ours, name)) is type(getattr(theirs, name)), (rec, name)
    data = bytes(range(8))
    rec = (5, 1, 0x123, 0, 8, 0, 2, 8, data)
    before = sys.getrefcount(data)
    msg = ring._record_message(channels, rec)
    after = sys.getrefcount(data)  # read outside the assert: pytest's rewriting holds its operands
    assert sys.getrefcount(msg) == 2
    assert after == before  # no reference to the record's data kept or leaked
    for bad in ((channels, rec[:8]), ([], rec), (channels, (*rec[:8], bytearray(b"x")))):
        with pytest.raises(TypeError):
            ring._record_message(*bad)


@pytest.mark.skipif(ring._order_key is None, reason="hil._native is not built here (the pure-Python path)")
def test_the_compiled_order_key_is_the_lockstep_key() -> None:
    """hil._native.order_key(parts, record) is RingPort._key's lock-step tuple (t, priority, sender name,
    seq), the parts made on first use from the real bus file's slot names."""
    assert ring._order_key is not None
    mapping = shm.Mapping(name=f"order-key-{os.getpid()}")
    try:
        shared = SharedBus(mapping)
        for index, name in ((1, b"drive2"), (2, b"card1"), (5, b"drive2")):
            mapping.slots[index].name = name
        port = type("Port", (), {"lockstep": True, "_order": shared.order_parts})()
        records = [(t, seq, arb, flags, 8, 0, sender, 8, bytes(8))
                   for t in (0, 10_000, 2**62) for seq in (1, 2**40)
                   for arb, flags in ((0x080, 0), (0x080, 0x02), (0x181, 0x80), (0x1ABCDEF0, 0x01), (0x1ABCDEF0, 0x03))
                   for sender in (1, 2, 5)]
        for rec in records:
            assert ring._order_key(shared.order_parts, rec) == ring.RingPort._key(port, rec)  # type: ignore[arg-type]
        ours = sorted(records, key=lambda rec: ring._order_key(shared.order_parts, rec))  # type: ignore[misc]
        assert ours == sorted(records, key=lambda rec: ring.RingPort._key(port, rec))  # type: ignore[arg-type]
        with pytest.raises(TypeError):
            ring._order_key(shared.order_parts, records[0][:6])
    finally:
        mapping.close()
