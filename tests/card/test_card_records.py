"""The card's per-sample writers of the global memory (RecordWriter, LogAppender) store byte for byte what
the checked memory API stores, on real mapped memories; the converters' plain-code paths give the codes of
their ConverterCode paths."""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest
from card_helpers import unique

from hil.joint_card.converters import CODE_MAX, CODE_MIN, LSB, AnalogToDigital, DigitalToAnalog
from hil.memory import GlobalMemory, remove
from hil.memory.errors import AccessError, FieldValueError
from hil.memory.records import RecordWriter

STATUS = {"card_state": 5, "fault_bits": 0x0141, "drive_state": 0x0237, "download_error": 0, "position": -123456,
          "velocity": 789, "dac_code": -2048, "adc_code": 2047, "encoder_count": 65535, "cycles_used": 90,
          "sample_counter": 0xFFFFFFFF, "overrun_count": 3, "heartbeat": 7, "algorithm_version": 2,
          "algorithm_crc": 0xDEADBEEF, "algorithm_name": b"pid"}
EXCHANGE = {"sample_counter": 42, "position": -5, "velocity": 2**31 - 1, "card_state": 6}
ENTRY = {"sample_counter": 9, "position": 100, "setpoint_position": -100, "velocity": 3, "dac_code": 12,
         "adc_code": -7}


@pytest.fixture
def pair() -> Iterator[tuple[GlobalMemory, GlobalMemory, GlobalMemory]]:
    """Two fresh memories: (host of a, card side of a, card side of b); b's host is closed at the end too."""
    names = [unique("rw"), unique("rw")]
    hosts = [GlobalMemory.create(n, axes=2, sample_period=1e-3) for n in names]
    cards = [GlobalMemory.open(n, side="card", card=0) for n in names]
    try:
        yield hosts[0], cards[0], cards[1]
    finally:
        for m in cards + hosts:
            m.close()
        for n in names:
            remove(n)


def _region(mem: GlobalMemory, view: object) -> bytes:
    a = 2 * view.address  # type: ignore[attr-defined]
    return bytes(mem.mapping[a : a + view.spec.size])  # type: ignore[attr-defined]


@pytest.mark.parametrize(("block", "fields"), [("status", STATUS), ("exchange", EXCHANGE)])
def test_writer_stores_what_the_checked_write_stores(pair: tuple[GlobalMemory, ...], block: str,
                                                     fields: dict[str, object]) -> None:
    _, a, b = pair
    fast_view, checked_view = getattr(a.card(0), block), getattr(b.card(0), block)
    writer = RecordWriter(fast_view)
    for _ in range(3):  # seq 1, 2, 3: each store is the record's next copy
        for name, value in fields.items():
            writer.values[writer.index[name]] = value
        writer.check()
        writer.store()
        checked_view.overwrite(**fields)
        assert _region(a, fast_view) == _region(b, checked_view)
    snap = fast_view.read()
    assert snap.seq == 3 and all(getattr(snap, k) == v or k == "algorithm_name" for k, v in fields.items())


def test_writer_check_refuses_what_the_memory_api_refuses(pair: tuple[GlobalMemory, ...]) -> None:
    host, card, _ = pair
    writer = RecordWriter(card.card(0).status)
    writer.check()  # the empty start values pass
    writer.values[writer.index["dac_code"]] = CODE_MAX + 1  # beyond the converter's declared range
    with pytest.raises(FieldValueError):
        writer.check()
    writer.values[writer.index["dac_code"]] = 0
    writer.values[writer.index["fault_bits"]] = 0x8000  # no such fault bit
    with pytest.raises(FieldValueError):
        writer.check()
    with pytest.raises(AccessError, match="written by the card"):
        RecordWriter(host.card(0).status)  # the host's side cannot write the card's status


def test_log_appender_writes_what_log_ring_append_writes(pair: tuple[GlobalMemory, ...]) -> None:
    host, a, b = pair
    hosts = [host, GlobalMemory.open(b.name, side="host")]
    try:
        fast, checked = a.card(0).log.appender(), b.card(0).log
        capacity = fast.capacity
        results: list[tuple[bool, bool]] = []
        for n in range(3 * capacity):
            if n % 7 == 0 and not capacity <= n < 2 * capacity + 5:  # the host drains, except for a while: overruns
                for h in hosts:
                    h.card(0).log.drain(limit=5)
            entry = {k: v + n % 1000 for k, v in ENTRY.items()}
            for name, value in entry.items():
                fast.values[fast.index[name]] = value
            results.append((fast.append(), checked.append(**entry)))
        assert all(x == y for x, y in results) and not all(x for x, _ in results)  # some were dropped
        assert checked.overruns > 0 and (fast.head, fast.overruns) == (checked.head, checked.overruns)
        for view_a, view_b in ((a.card(0).log.card_side, b.card(0).log.card_side),
                               *((a.card(0).log.entry(k), b.card(0).log.entry(k)) for k in range(capacity))):
            assert _region(a, view_a) == _region(b, view_b)
        again = a.card(0).log.appender()  # a restarted card goes on where the ring is
        assert (again.head, again.overruns) == (fast.head, fast.overruns)
        host.card(0).log.drain()
        assert again.append()
        side = a.card(0).log.card_side.read()
        assert (side.head, side.overruns) == (fast.head + 1, fast.overruns) and fast.overruns > 0
    finally:
        hosts[1].close()


def test_converter_codes_without_converter_code_objects() -> None:
    dac, adc = DigitalToAnalog(), AnalogToDigital()
    volts = [k * LSB / 3 for k in range(-3 * 2100, 3 * 2100, 7)] + [math.nan, -math.inf, math.inf, 10.0, -10.0]
    for v in volts:
        ref_d, ref_a = DigitalToAnalog().write_volts(v), AnalogToDigital().quantise(v)
        assert dac.latch_volts(v) == (ref_d.code, ref_d.saturated) and dac.last.code == ref_d.code
        assert adc.convert_volts(v) == (ref_a.code, ref_a.saturated) and adc.last.code == ref_a.code
        assert CODE_MIN <= dac.code <= CODE_MAX
