"""The address map: validated at import, round-trips with construct, fast codec == construct, docs current."""

from __future__ import annotations

import struct
from typing import Any

import construct as c
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.canopen.protocol import Statusword
from hil.errors import ConfigError
from hil.memory import GlobalMemory, MapError, address_map
from hil.memory import layout as L
from hil.memory.addrmap import BlockSpec, derive, spec
from hil.memory.docs import DOCS_PATH, generate
from hil.memory.values import to_phys

ALL_BLOCKS = [L.HEADER, L.COMMAND, L.STATUS, L.MAILBOX_H2C, L.MAILBOX_C2H, L.LOG_CARD, L.LOG_HOST, L.SENSORS,
              L.DPRAM, L.EXCHANGE, L.DOWNLOAD_REQUEST, L.DOWNLOAD_STATUS, L.LOG_ENTRY]
IDS = [f"{d.name}-{d.access.value}" for d in ALL_BLOCKS]


def canonical_bytes(b: BlockSpec) -> st.SearchStrategy[bytes]:
    """Bytes of a block in canonical form: padding zero, strings ASCII NUL-padded, flags only known bits."""
    parts: list[st.SearchStrategy[bytes]] = []
    at = 0
    for f in b.fields:
        if f.offset > at:
            parts.append(st.just(b"\0" * (f.offset - at)))
        if f.meta.kind == "str":
            parts.append(st.text(alphabet="abcdefghijklmnopqrstuvwxyz0123456789_-", max_size=f.size)
                         .map(lambda s, n=f.size: s.encode().ljust(n, b"\0")))
        elif f.meta.kind == "flags":
            assert f.meta.enum is not None
            mask = 0
            for m in f.meta.enum:
                mask |= int(m)
            parts.append(st.integers(0, 0xFFFF).map(lambda v, m=mask: struct.pack("<H", v & m)))
        else:
            parts.append(st.binary(min_size=f.size, max_size=f.size))
        at = f.offset + f.size
    if at < b.size:
        parts.append(st.just(b"\0" * (b.size - at)))
    return st.tuples(*parts).map(b"".join)


def common(con: c.Construct, data: bytes, obj: Any, size: int) -> None:
    """construct's declarativeunittest.common: parse, build and size agree."""
    assert con.parse(data) == obj
    assert con.build(obj) == data
    assert con.sizeof() == size


def test_both_full_maps_are_valid_and_fit() -> None:
    for layout in L.CardLayout:
        m = address_map(layout, L.MAX_CARDS)
        assert len(m.mapped) == L.WORDS
        assert sum(m.mapped) < L.WORDS  # room left
        assert m.placement("card7.status").base == 0x0100 + 7 * 0x100 + 0x10
    assert sum(r.words for r in L.REGIONS) == L.WORDS
    assert address_map(L.CardLayout.SCARA, 1).placement("download.request").base == L.Region.DOWNLOAD
    assert L.STAGING_WORDS * 2 == L.STAGING_BYTES >= 16384


def test_status_and_command_hold_what_the_other_engineers_need() -> None:
    status = {f.name for f in spec(L.STATUS).fields}
    assert {"card_state", "fault_bits", "drive_state", "position", "velocity", "dac_code", "adc_code",
            "encoder_count", "sample_counter", "overrun_count", "heartbeat", "algorithm_name",
            "algorithm_version", "algorithm_crc", "download_error"} <= status
    assert spec(L.STATUS).field("position").size == 4
    command = {f.name for f in spec(L.COMMAND).fields}
    assert {"servo_request", "reset_request", "control_mode", "setpoint_position", "setpoint_velocity",
            "feedforward", "trajectory_slot", "algorithm_control"} <= command
    sensors = {f.name for f in spec(L.SENSORS).fields}
    assert {"motor_resolver", "coarse_resolver", "fine_resolver", "motor_temperature", "strain_torque",
            "bus_voltage", "bus_current", "fault_status"} <= sensors
    assert "torque_command" in {f.name for f in spec(L.DPRAM).fields}
    assert {"request", "length", "image_crc", "chunk_index"} <= {f.name for f in spec(L.DOWNLOAD_REQUEST).fields}
    assert {"status", "error_code"} <= {f.name for f in spec(L.DOWNLOAD_STATUS).fields}


def test_declaration_errors_are_caught() -> None:
    misaligned = L.BlockDecl("bad", c.Struct(L.num("a", "u16", "a"), L.num("b", "u32", "b")), L.Access.HOST, False,
                             "32-bit field at an odd word offset")
    with pytest.raises(MapError, match="not 32-bit aligned"):
        derive(misaligned)
    no_crc = L.BlockDecl("bad", c.Struct(L.seq(), L.num("a", "u16", "a"), L.reserved(1)), L.Access.HOST, True, "")
    with pytest.raises(MapError, match="ends with the 32-bit crc"):
        derive(no_crc)
    undeclared = L.BlockDecl("bad", c.Struct("a" / c.Int16ul), L.Access.HOST, False, "")
    with pytest.raises(MapError, match="declare fields"):
        derive(undeclared)


def test_overlapping_and_outside_blocks_are_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    big = L.BlockDecl("big", c.Struct(L.seq(), *[L.num(f"x{i}", "u16", "x") for i in range(40)], L.crc()),
                      L.Access.HOST, True, "too big for its slot")
    monkeypatch.setitem(L.WINDOW_BLOCKS, L.CardLayout.SCARA, ((L.WindowOffset.COMMAND, big),
                                                              (L.WindowOffset.STATUS, L.STATUS)))
    address_map.cache_clear()
    try:
        with pytest.raises(MapError, match="do not fit"):
            address_map(L.CardLayout.SCARA, 2)
        too_long = L.RegionDecl("x", L.Region.TOP_RESERVED, 0x2000, "", False)
        monkeypatch.setattr(L, "REGIONS", (*L.REGIONS[:-1], too_long))
        monkeypatch.setitem(L.WINDOW_BLOCKS, L.CardLayout.SCARA, ((L.WindowOffset.COMMAND, L.COMMAND),))
        with pytest.raises(MapError, match="not at 0x8000"):
            address_map(L.CardLayout.SCARA, 2)
    finally:
        address_map.cache_clear()


def test_statusword_bit_order_is_pinned() -> None:
    """ByteSwapped(BitStruct) on a little-endian register: bit 0 is the low bit of the first byte."""
    con = spec(L.STATUS).field("drive_state")
    reg = L.STATUS.struct
    data = bytearray(spec(L.STATUS).size)
    struct.pack_into("<H", data, con.offset, 0x0001 | 0x0400)  # ready_to_switch_on, target_reached
    parsed = reg.parse(bytes(data))
    assert parsed.drive_state.ready_to_switch_on and parsed.drive_state.target_reached
    assert not parsed.drive_state.bit15 and not parsed.drive_state.fault
    phys = to_phys(con, 0x0401)
    assert phys["ready_to_switch_on"] and phys["target_reached"] and sum(phys.values()) == 2
    assert reg.build(parsed) == bytes(data)
    assert L.STATUSWORD_BITS[-1 - 2] == Statusword.OPERATION_ENABLED.name.lower()  # read from hil.canopen.protocol


@pytest.mark.parametrize("decl", ALL_BLOCKS, ids=IDS)
def test_round_trip_example(decl: L.BlockDecl) -> None:
    b = spec(decl)
    data = bytes(b.size)
    common(decl.struct, data, decl.struct.parse(data), b.size)
    assert decl.struct.parse(decl.struct.build(decl.struct.parse(data))) == decl.struct.parse(data)


@pytest.mark.parametrize("decl", ALL_BLOCKS, ids=IDS)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_round_trip_property_and_fast_codec_agrees(decl: L.BlockDecl, data: st.DataObject) -> None:
    b = spec(decl)
    raw = data.draw(canonical_bytes(b))
    parsed = decl.struct.parse(raw)
    assert decl.struct.build(parsed) == raw  # build(parse(b)) == b
    assert decl.struct.parse(decl.struct.build(parsed)) == parsed  # parse(build(x)) == x
    # the hot path's struct codec reads the same values construct does
    fast = b.codec.unpack(raw)
    for f, v in zip(b.value_fields, fast, strict=True):
        cv = parsed[f.name]
        if f.meta.kind == "str":
            assert to_phys(f, v) == cv
        elif f.meta.kind == "bits":
            assert to_phys(f, v) == {k: cv[k] for k in f.meta.bits}
        elif f.meta.kind == "flags":
            assert int(to_phys(f, v)) == sum(int(m) for m in f.meta.enum or () if cv[m.name])
        else:
            assert int(cv) == v
    if decl.consistent:
        assert b.body.pack(*fast) == raw[:-4]


def test_committed_registers_md_is_current() -> None:
    assert DOCS_PATH.exists(), "docs/registers.md missing: python -m hil.memory.docs --write"
    assert DOCS_PATH.read_text(encoding="utf-8") == generate(), "stale: run python -m hil.memory.docs --write"


def test_docs_list_every_block_field() -> None:
    text = generate()
    for decl in ALL_BLOCKS:
        for f in spec(decl).fields:
            assert f"| {f.name} |" in text


def test_importing_the_memory_stays_light() -> None:
    """Card, host and `hil mem` processes open the memory quickly: no numpy/scipy behind it. The memory
    reads ImageErrorCode from firmware_models at import, which loads no model."""
    import subprocess
    import sys

    code = "import sys, hil.memory; bad = [m for m in ('scipy', 'numpy', 'firmware_models.pid', " \
           "'firmware_models.adaptive', 'firmware_models.state_space') if m in sys.modules]; " \
           "sys.exit(', '.join(bad) or None)"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr


def test_a_card_window_beyond_the_axes_is_named_by_its_one_based_axis(host: GlobalMemory, mem_name: str) -> None:
    with pytest.raises(ConfigError, match=r"axis 5 does not exist: memory .* has axes 1\.\.4"):
        GlobalMemory.open(mem_name, side="card", card=4)
