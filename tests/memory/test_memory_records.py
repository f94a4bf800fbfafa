"""The generated record writers agree with the general checked path, byte for byte and error for error."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import uniq_tool_memories

from hil.memory import GlobalMemory, RecordView
from hil.memory.addrmap import FieldInfo
from hil.memory.errors import MemoryFault


@pytest.fixture(scope="module")
def pair() -> Iterator[tuple[GlobalMemory, GlobalMemory]]:
    """Two uniq memories opened as tool: every record layout, every record writable."""
    with uniq_tool_memories("rec") as mems:
        yield mems


RECORDS = ["card0.command", "card0.status", "card0.mailbox_h2c", "card0.mailbox_c2h", "card0.log_card",
           "card0.log_host", "card0.sensors", "card0.dpram", "exchange1", "log0[3]", "download.request",
           "download.status"]


def values_for(f: FieldInfo) -> st.SearchStrategy[Any]:
    """Valid raw values, edge values just outside the range, and values of the wrong kind."""
    wrong = st.sampled_from([True, 1.5, None, "x" * (f.size + 1)])
    if f.meta.kind == "str":
        return st.one_of(st.binary(max_size=f.size), st.text("abc", max_size=f.size), st.binary(min_size=f.size + 1,
                         max_size=f.size + 2), wrong)
    lo, hi = f.raw_range
    names = [m.name for m in f.meta.enum] if f.meta.enum is not None else ["NOPE"]
    return st.one_of(st.integers(lo, hi), st.sampled_from([lo - 1, hi + 1, lo, hi, 0xFFFF, -1]), wrong,
                     st.sampled_from(names))


def _apply(view: RecordView, keep: bool, fields: dict[str, Any], general: bool) -> tuple[str, str] | None:
    try:
        if general:
            view._write_checked(dict(fields), keep)
        elif keep:
            view.write(**fields)
        else:
            view.overwrite(**fields)
    except (MemoryFault, TypeError) as exc:
        return type(exc).__name__, str(exc)
    return None


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_generated_writers_match_the_checked_path(pair: tuple[GlobalMemory, GlobalMemory], data: st.DataObject) -> None:
    fast_mem, ref_mem = pair
    path = data.draw(st.sampled_from(RECORDS))
    keep = data.draw(st.booleans())
    fast, ref = fast_mem.view(path), ref_mem.view(path)
    names = list(fast.spec.value_fields[1:])
    chosen = data.draw(st.lists(st.sampled_from(names), unique_by=lambda f: f.name, max_size=len(names)))
    fields = {f.name: data.draw(values_for(f)) for f in chosen}
    if data.draw(st.booleans()):
        fields[data.draw(st.sampled_from(["seq", "crc", "nosuch"]))] = 1
    a, b = fast.address, ref.address
    # with several bad fields the error names the first in declaration order, then unknown names
    order = {f.name: i for i, f in enumerate(names)}
    ordered = dict(sorted(fields.items(), key=lambda kv: order.get(kv[0], len(order))))
    assert _apply(fast, keep, fields, general=False) == _apply(ref, keep, ordered, general=True)
    size = fast.spec.size
    assert bytes(fast_mem._mm[2 * a : 2 * a + size]) == bytes(ref_mem._mm[2 * b : 2 * b + size])
    assert fast.read() == ref.read()


def test_a_refused_write_changes_nothing(pair: tuple[GlobalMemory, GlobalMemory]) -> None:
    mem = pair[0]
    st_ = mem.view("card1.status")
    st_.overwrite(position=5, dac_code=7)
    before = bytes(mem._mm[2 * st_.address : 2 * st_.address + st_.spec.size])
    for bad in ({"dac_code": 2048}, {"position": True}, {"fault_bits": 0x8000}, {"algorithm_name": b"123456789"},
                {"card_state": "NOPE"}, {"nosuch": 1}, {"seq": 3}):
        with pytest.raises(MemoryFault):
            st_.overwrite(**bad)
        with pytest.raises(MemoryFault):
            st_.write(**bad)
    assert bytes(mem._mm[2 * st_.address : 2 * st_.address + st_.spec.size]) == before


def test_the_card_side_refuses_the_host_block_on_the_fast_path(mem_name: str) -> None:
    with GlobalMemory.create(mem_name, axes=2) as host, GlobalMemory.open(mem_name, side="card", card=1) as card:
        with pytest.raises(MemoryFault, match="written by the host"):
            card.card(1).command.overwrite(setpoint_position=1)
        with pytest.raises(MemoryFault, match="belongs to card 0; this memory is open as card 1"):
            card.card(0).status.overwrite(position=1)
        with pytest.raises(MemoryFault, match="written by the card"):
            host.card(0).status.write(position=1)
        card.card(1).status.overwrite(position=-7)
        assert host.card(1).status.position == -7


def test_written_says_whether_the_words_hold_a_whole_record_without_waiting(
        pair: tuple[GlobalMemory, GlobalMemory]) -> None:
    mem = pair[0]
    view = mem.view("vme15")  # the VME answer record (created whole, every field 0)
    view.overwrite(request=7)
    assert view.written() and view.read().request == 7
    a = 2 * view.address + 4  # one byte of its body changed behind the protocol's back: torn
    mem.mapping[a] ^= 0xFF
    assert not view.written()  # said at once; a read would retry it until its timeout
    view.overwrite(request=8)
    assert view.written()
