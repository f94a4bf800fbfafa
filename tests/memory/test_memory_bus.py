"""The mapping, bus cycles, byte lanes, bus errors, side checks and typed views (one process)."""

from __future__ import annotations

import dataclasses
import logging
import os
import stat
import struct
import time
from pathlib import Path

import pytest

from hil.errors import ConfigError, HilError, MemoryFault
from hil.memory import (
    AccessError,
    BusError,
    CardFault,
    CardState,
    ConsistencyError,
    ControlMode,
    FieldValueError,
    GlobalMemory,
    Lane,
    LayoutError,
    MemoryExistsError,
    MemoryNotFoundError,
    UnknownFieldError,
    address_map,
    memory_path,
    remove,
)
from hil.memory import layout as L
from hil.memory.addrmap import spec
from hil.memory.docs import generate
from hil.memory.values import forget_unimplemented_warnings


def snapshot(mem: GlobalMemory) -> bytes:
    return mem.image()


# ---- the mapping ---------------------------------------------------------------------------------


def test_create_writes_header_with_owner_only_file(host: GlobalMemory, run_dir: Path) -> None:
    path = run_dir / f"{host.name}.mem"
    assert host.path == path
    st_ = os.stat(path)
    assert st_.st_size == 65536
    assert stat.S_IMODE(st_.st_mode) == 0o600
    h = host.header.read()
    assert (h.magic, h.layout_version, h.axes, h.words) == (L.MAGIC, L.LAYOUT_VERSION, 4, 32768)
    assert host.sample_period == pytest.approx(0.001)
    assert h.phys.card_layout is L.CardLayout.SCARA
    assert host.read_word(0) == L.MAGIC & 0xFFFF


def test_open_by_name_sees_the_same_words(host: GlobalMemory) -> None:
    host.write_word(0x1000, 0xBEEF)
    with GlobalMemory.open(host.name, side="card") as other:
        assert other.read_word(0x1000) == 0xBEEF
        assert other.axes == 4 and other.layout is L.CardLayout.SCARA


def test_create_twice_and_open_missing_fail_clearly(host: GlobalMemory) -> None:
    with pytest.raises(MemoryExistsError, match="already exists"):
        GlobalMemory.create(host.name)
    with pytest.raises(MemoryNotFoundError, match="hil mem create"):
        GlobalMemory.open("no-such-memory")
    with pytest.raises(ConfigError, match="bad memory name"):
        GlobalMemory.open("../escape")
    with pytest.raises(ConfigError):
        GlobalMemory.create("x-bad-axes", axes=9)
    with pytest.raises(ConfigError):
        GlobalMemory.create("x-bad-axes", card_layout="delta")
    with pytest.raises(ConfigError, match=r"has axes 1\.\.4"):
        GlobalMemory.open(host.name, side="card", card=5)
    with pytest.raises(ConfigError):
        GlobalMemory.open(host.name, side="sideways")
    assert not memory_path("x-bad-axes").exists()


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda p: p.write_bytes(b"\0" * 1000), "is 1000 bytes"),
        (lambda p: p.write_bytes(b"XXXX" + b"\0" * 65532), "not a global memory"),
        (lambda p: p.write_bytes(struct.pack("<IH", L.MAGIC, 99) + b"\0" * 65530), "layout version 99"),
    ],
    ids=["size", "magic", "version"],
)
def test_wrong_file_is_refused(mem_name: str, damage: object, message: str) -> None:
    path = memory_path(mem_name)
    damage(path)  # type: ignore[operator]
    with pytest.raises(LayoutError, match=message):
        GlobalMemory.open(mem_name)


def test_remove_is_explicit_and_idempotent(mem_name: str) -> None:
    mem = GlobalMemory.create(mem_name)
    assert mem.remove() is True
    assert mem.remove() is False
    assert remove(mem_name) is False
    assert mem.read_word(0) == L.MAGIC & 0xFFFF  # the mapping stays valid until closed
    mem.close()
    mem.close()
    assert not memory_path(mem_name).exists()


def test_close_while_a_compiled_loop_holds_the_mapping_raises_nothing(mem_name: str) -> None:
    """A node's clean-up closes its memory while the exception that ends it still holds a compiled loop,
    and with it a buffer of the mapping: the close must not raise (BufferError) over that exception."""
    mem = GlobalMemory.create(mem_name)
    held = memoryview(mem._mm)  # what hil/uniq/_fast.c's CardLoop holds (its ``memory=``)
    mem.close()
    assert held[:2].tobytes() == (L.MAGIC & 0xFFFF).to_bytes(2, "little")  # it goes with its last holder
    held.release()
    mem.remove()


def test_error_tree() -> None:
    assert issubclass(BusError, MemoryFault) and issubclass(MemoryFault, HilError)
    assert issubclass(AccessError, MemoryFault) and issubclass(ConsistencyError, TimeoutError)


# ---- bus cycles ----------------------------------------------------------------------------------


def test_word_and_byte_lanes(host: GlobalMemory) -> None:
    host.write_word(0x1000, 0x1234)
    assert host.read_byte(0x1000, Lane.LOW) == 0x34
    assert host.read_byte(0x1000, Lane.HIGH) == 0x12
    host.write_byte(0x1000, Lane.HIGH, 0xAB)
    assert host.read_word(0x1000) == 0xAB34
    host.write_byte(0x1000, Lane.LOW, 0xCD)
    assert host.read_word(0x1000) == 0xABCD
    assert host._mm[0x2000:0x2002] == b"\xcd\xab"  # little-endian in the file
    host.write_word(0x1001, -1)
    assert host.read_word(0x1001) == 0xFFFF


def test_byte_cycle_inside_a_record_keeps_it_consistent(host: GlobalMemory) -> None:
    cmd = host.card(1).command
    cmd.write(setpoint_position=0x01020304)
    addr = cmd.address + cmd.spec.field("setpoint_position").offset // 2
    host.write_byte(addr, Lane.HIGH, 0xFF)
    assert cmd.setpoint_position == 0x0102FF04
    assert cmd.retries == 0


@pytest.mark.parametrize(
    "address", [-1, -4097, -40000, -70000, 0x8000, 0xFFFF, 0x10000, 0x0010, 0x00FF, 0x7000, 0x7FFF, 0x0500, 0x010E]
)
def test_bus_error_outside_map_and_in_holes(host: GlobalMemory, address: int) -> None:
    before = snapshot(host)
    with pytest.raises(BusError, match="bus error"):
        host.read_word(address)
    with pytest.raises(BusError):
        host.write_word(address, 1)
    with pytest.raises(BusError):
        host.read_byte(address, Lane.HIGH)
    with pytest.raises(BusError):
        host.write_byte(address, Lane.LOW, 1)
    assert snapshot(host) == before


def test_absent_card_window_is_a_hole(host: GlobalMemory) -> None:
    with pytest.raises(BusError, match="card 5"):
        host.read_word(0x0100 + 5 * 0x100 + 0x10)
    with pytest.raises(BusError):
        host.card(4)


def test_non_integer_address_and_bad_values(host: GlobalMemory) -> None:
    before = snapshot(host)
    with pytest.raises(BusError):
        host.read_word(1.5)  # type: ignore[arg-type]
    with pytest.raises(FieldValueError):
        host.write_word(0x1000, 0x10000)
    with pytest.raises(FieldValueError):
        host.write_byte(0x1000, Lane.LOW, 256)
    with pytest.raises(FieldValueError):
        host.write_byte(0x1000, 2, 1)
    assert snapshot(host) == before


def test_side_checks_on_bus_writes(host: GlobalMemory) -> None:
    status_addr = host.card(0).status.address + 6
    before = snapshot(host)
    with pytest.raises(AccessError, match="written by the card; this memory is open as host"):
        host.write_word(status_addr, 1)
    with pytest.raises(AccessError, match="read-only"):
        host.write_word(0, 1)
    with pytest.raises(AccessError, match="consistency protocol"):
        host.write_word(host.card(0).command.address, 1)
    assert snapshot(host) == before
    with GlobalMemory.open(host.name, side="card", card=1) as card1:
        with pytest.raises(AccessError, match="written by the host"):
            card1.write_word(0x1000, 1)
        with pytest.raises(AccessError, match="belongs to card 0"):
            card1.write_word(status_addr, 1)
        card1.write_word(host.card(1).status.address + 6, 42)
        assert host.card(1).status.position == 42
    assert host.header.host_heartbeat == 0
    host.header.host_heartbeat = 7
    assert host.read_word(0x000E) == 7


# ---- typed views ---------------------------------------------------------------------------------


def test_typed_raw_and_physical_views(host: GlobalMemory) -> None:
    with GlobalMemory.open(host.name, side="card", card=2) as card:
        st = card.card(2).status
        st.write(card_state="RUNNING", position=-123456789, velocity=77, dac_code=2047, adc_code=-2048,
                 algorithm_name="pid", drive_state=0x0027, fault_bits=0x41)
        st.phys.dac_code = -10.0
    view = host.card(2).status
    assert view.position == -123456789
    snap = view.read()
    assert snap.card_state == CardState.RUNNING and snap.phys.card_state is CardState.RUNNING
    assert snap.dac_code == -2048 and snap.phys.dac_code == pytest.approx(-10.0)
    assert snap.phys.adc_code == pytest.approx(-10.0)
    assert snap.algorithm_name == b"pid\0\0\0\0\0" and snap.phys.algorithm_name == "pid"
    assert snap.phys.drive_state["operation_enabled"] and not snap.phys.drive_state["fault"]
    assert snap.phys.fault_bits == L.CardFault.OVERRUN | L.CardFault.DA_SATURATED
    assert host.get("card2.status.position") == -123456789
    assert host.get_phys("card2.status.dac_code") == pytest.approx(-10.0)


def test_writes_check_values_and_leave_memory_unchanged(host: GlobalMemory) -> None:
    cmd = host.card(0).command
    cmd.write(control_mode=ControlMode.POSITION, setpoint_position=5)
    before = snapshot(host)
    for bad in ({"feedforward": 4000}, {"control_mode": "NOPE"}, {"setpoint_position": 2**31},
                {"setpoint_position": 1.5}, {"control_mode": True}):
        with pytest.raises(FieldValueError):
            cmd.write(**bad)
    with pytest.raises(FieldValueError, match="outside"):
        cmd.write_phys(feedforward=11.0)
    with pytest.raises(UnknownFieldError):
        cmd.write(no_such_field=1)
    with pytest.raises(AccessError):
        cmd.write(seq=9)
    with pytest.raises(AccessError):
        host.card(0).status.write(position=1)
    with pytest.raises(AccessError):
        host.header.write(axes=2)
    assert snapshot(host) == before
    cmd.phys.feedforward = 1.0
    assert cmd.feedforward == 205  # round(1.0 / (20/4096))
    cmd.setpoint_position = -7
    assert cmd.read().setpoint_position == -7 and cmd.control_mode == ControlMode.POSITION


def test_tool_side_is_permissive_but_not_for_constants(host: GlobalMemory) -> None:
    with GlobalMemory.open(host.name, side="tool") as tool:
        tool.card(0).status.write(position=9)
        tool.card(0).command.write(setpoint_position=8)
        with pytest.raises(AccessError):
            tool.header.write(magic=0)
    assert host.card(0).status.position == 9


def test_uniq_window_holds_the_seed_002_structure(uniq: GlobalMemory) -> None:
    with GlobalMemory.open(uniq.name, side="card", card=1) as card:
        card.card(1).sensors.write_phys(motor_temperature=61.5, bus_voltage=150.0, bus_current=-12.5,
                                        strain_torque=-100.0)
        card.card(1).sensors.write(fault_status="TORQUE_LIMIT|AMPLIFIER_OFF", pwm=24)
    s = uniq.card(1).sensors.read().phys
    assert s.motor_temperature == pytest.approx(61.5)
    assert s.bus_voltage == pytest.approx(150.0) and s.bus_current == pytest.approx(-12.5)
    assert s.fault_status == L.UniqFault.TORQUE_LIMIT | L.UniqFault.AMPLIFIER_OFF
    uniq.card(1).dpram.write_phys(torque_command=12.34)
    assert uniq.card(1).dpram.phys.torque_command == pytest.approx(12.34)
    assert uniq.amap.placement("card1.sensors").base == 0x0200 + 0x80
    with pytest.raises(UnknownFieldError):
        uniq.amap.resolve("card1.sensors.nothing")


def test_scara_has_no_uniq_blocks(host: GlobalMemory) -> None:
    with pytest.raises(UnknownFieldError):
        host.card(0).sensors  # noqa: B018
    with pytest.raises(BusError):
        host.read_word(0x0100 + 0x80)


def test_a_corrupted_record_is_detected_not_returned(host: GlobalMemory) -> None:
    st = host.card(0).status
    good = st.read()  # the view now holds a checked copy ...
    assert st.read() is good  # ... and serves it while the bytes are unchanged
    host._w[st.address + 6] ^= 1  # a raw store that bypasses the protocol
    with pytest.raises(ConsistencyError, match="checksum"):
        st.read()
    assert st.retries > 0


# ---- mailbox and logging ring (one process) -------------------------------------------------------


def test_mailbox_flag_raised_by_write_cleared_by_take(host: GlobalMemory) -> None:
    with GlobalMemory.open(host.name, side="card", card=3) as card:
        hbox, cbox = host.card(3).mailbox, card.card(3).mailbox
        assert not cbox.pending and cbox.take() is None
        hbox.send(7, 1, 0xDEADBEEF)
        assert cbox.pending
        msg = cbox.take()
        assert msg is not None and (msg.code, msg.arg, msg.value, msg.missed) == (7, 1, 0xDEADBEEF, 0)
        assert not cbox.pending
        hbox.send(1)
        hbox.send(2)
        msg = cbox.take()
        assert msg is not None and msg.code == 2 and msg.missed == 1
        assert cbox.wait(0.05) is None
        cbox.send(9)
        assert hbox.wait(0.05) is not None and not hbox.pending


def test_log_ring_fills_drains_and_detects_overrun(host: GlobalMemory) -> None:
    with GlobalMemory.open(host.name, side="card", card=0) as card:
        ring = card.card(0).log
        for k in range(ring.capacity + 5):
            assert ring.append(sample_counter=k, position=-k) == (k < ring.capacity)
        assert ring.overruns == 5
        got = host.card(0).log.drain(limit=10)
        assert [e.sample_counter for e in got] == list(range(10))
        assert ring.append(sample_counter=1000, position=0)
        rest = host.card(0).log.drain()
        assert [e.index for e in rest] == list(range(10, ring.capacity + 1))
        assert rest[-1].sample_counter == 1000 and len(host.card(0).log) == 0
    with pytest.raises(AccessError):
        host.card(0).log.append(sample_counter=1)


def test_exchange_and_download_area(host: GlobalMemory) -> None:
    with GlobalMemory.open(host.name, side="card", card=1) as card:
        card.exchange(1).write(position=11, velocity=-1, sample_counter=3, card_state="RUNNING")
        with pytest.raises(AccessError):
            card.exchange(2).write(position=1)
        card.download.status.write(status="REFUSED", error_code="BAD_CRC", transfer_error="NONE", card=1)
        with pytest.raises(AccessError):
            card.download.staging.write(b"xx")
    entries = host.exchange_all()
    assert [e.position for e in entries] == [0, 11, 0, 0]
    image = bytes(range(256)) * 64  # 16 KiB
    host.download.staging.write(image)
    host.download.request.write(request="BEGIN", card=1, length=len(image), image_crc=123)
    assert host.download.staging.read(len(image)) == image
    from firmware_models.errors import ImageErrorCode

    assert host.download.status.read().phys.error_code is ImageErrorCode.BAD_CRC
    with pytest.raises(BusError):
        host.download.staging.write(b"x" * 16386)


def test_creation_is_deterministic(mem_name: str) -> None:
    """Nothing run-specific in the image: lock-step runs can compare memory images bit for bit."""
    other = f"{mem_name}-b"
    try:
        with GlobalMemory.create(mem_name, axes=3, card_layout="uniq") as a, \
                GlobalMemory.create(other, axes=3, card_layout="uniq") as b:
            assert snapshot(a) == snapshot(b)
    finally:
        remove(other)


def test_download_records_ring_a_doorbell(host: GlobalMemory) -> None:
    status = host.download.status
    seq = status.seq
    t0 = time.monotonic()
    assert status.wait_change(seq, timeout=0.05) is False
    assert time.monotonic() - t0 >= 0.045
    with GlobalMemory.open(host.name, side="card", card=0) as card:
        card.download.status.write(status="BUSY", card=0)
    assert status.wait_change(seq, timeout=1.0) is True
    assert status.read().phys.status is L.DownloadStatus.BUSY


# ---- declared but not implemented ----------------------------------------------------------------


def _unimplemented(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [r.getMessage() for r in caplog.records if "declared but not implemented" in r.getMessage()]


def test_a_write_to_a_field_declared_but_not_implemented_logs_once(host: GlobalMemory,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    forget_unimplemented_warnings()
    caplog.set_level(logging.WARNING, logger="hil.memory")
    host.card(0).command.write(setpoint_position=5, servo_request="ON")  # implemented fields: silent
    host.header.host_heartbeat = 1  # a plain view
    host.write_word(0x000E, 2)  # a bus cycle (the fast path leaves it to the slow one)
    host.card(0).command.write(trajectory_slot=3)  # a generated record writer
    host.card(0).command.write(trajectory_slot=4, control_mode="TRAJECTORY")  # the general path
    messages = _unimplemented(caplog)
    assert len(messages) == 3, messages  # host_heartbeat, trajectory_slot, control_mode = TRAJECTORY: once each
    assert any("header.host_heartbeat" in m and "no card watches it" in m for m in messages)
    assert any("card0.command.trajectory_slot" in m for m in messages)
    assert any("card0.command.control_mode = 4" in m for m in messages)
    assert host.card(0).command.trajectory_slot == 4 and host.read_word(0x000E) == 2  # written all the same


def test_unimplemented_flag_bits_and_blocks_are_logged_by_bit_and_field(
        mem_name: str, caplog: pytest.LogCaptureFixture) -> None:
    forget_unimplemented_warnings()
    caplog.set_level(logging.WARNING, logger="hil.memory")
    with GlobalMemory.create(mem_name, axes=1, card_layout="uniq", side="tool") as mem:
        st = mem.card(0).status
        st.write(fault_bits=int(CardFault.OVERRUN | CardFault.CAN))  # implemented bits: silent
        assert _unimplemented(caplog) == []
        st.write(fault_bits=int(CardFault.WATCHDOG | CardFault.OVERRUN))
        st.overwrite(fault_bits=int(CardFault.WATCHDOG))  # the same bit again: already said
        mem.card(0).sensors.write(pwm=24)  # the UNIQ card's sensor structure (hil uniq writes it): silent
        messages = _unimplemented(caplog)
    assert len(messages) == 1, messages
    assert "card0.status.fault_bits bit 0x0200" in messages[0] and "no watchdog" in messages[0]


def test_the_declaration_and_the_docs_say_what_is_not_implemented() -> None:
    status = address_map(L.CardLayout.UNIQ, 1).placement("card0.status").block
    assert status.field("fault_bits").meta.not_implemented_values.keys() >= {CardFault.HOST_HEARTBEAT,
                                                                              CardFault.WATCHDOG}
    header = address_map(L.CardLayout.SCARA, 1).placement("header").block
    assert header.field("host_heartbeat").not_implemented and not header.field("axes").not_implemented
    assert not address_map(L.CardLayout.UNIQ, 1).placement("card0.sensors").block.field("pwm").not_implemented
    declared_only = spec(dataclasses.replace(L.SENSORS, not_implemented="declared only"))  # a block's tag: its fields
    assert declared_only.field("pwm").not_implemented and not declared_only.field("seq").not_implemented
    text = generate()
    assert "| host_heartbeat |" in text and "**Not implemented:** no host increments it" in text
    assert "WATCHDOG (not implemented" in text and "TRAJECTORY (not implemented" in text
    assert "Incremented by the host every sample; cards watch it" not in text  # what the code does not do
