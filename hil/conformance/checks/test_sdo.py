"""SDO: identity and device type, expedited and segmented transfers, abort codes (byte tables)."""

from __future__ import annotations

import struct

import canopen
import pytest

from hil.conformance.clauses import Clause, clause
from hil.conformance.probe import HEARTBEAT_TIME, DriveProbe
from hil.conformance.tester import abort_of

pytestmark = pytest.mark.hil_profile("drive")

TX, RX = "TX", "RX"  # TX: tester -> node (0x600+id), RX: node -> tester (0x580+id)

NO_OBJECT = 0x06020000
NO_SUBINDEX = 0x06090011
READ_ONLY = 0x06010002
LENGTH = 0x06070010  # data type does not match, length of service parameter does not match
TOO_LONG = 0x06070012
TOO_SHORT = 0x06070013
TOGGLE = 0x05030000


def h(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


def exchange(drive: DriveProbe, table: list[tuple[str, bytes]]) -> None:
    """Play a byte table: each TX request, the RX answer that must follow (exactly)."""
    pending: bytes | None = None
    for direction, data in table:
        if direction == TX:
            pending = data
            continue
        assert pending is not None
        reply = drive.tester.sdo(drive.node, pending)
        assert reply == data, f"TX {pending.hex(' ')}: RX {reply.hex(' ')}, expected {data.hex(' ')}"
        pending = None


def eds_default(eds: canopen.ObjectDictionary, index: int, subindex: int = 0) -> int:
    obj = eds[index]
    var = obj if isinstance(obj, canopen.objectdictionary.ODVariable) else obj[subindex]
    value = var.default
    assert isinstance(value, int), f"the EDS has no default for 0x{index:04X}:{subindex:02X}"
    return value


@clause(Clause.SDO_IDENTITY)
def test_device_type_and_identity(drive: DriveProbe, eds: canopen.ObjectDictionary) -> None:
    """0x1000 device type and 0x1018 vendor, product, revision as the EDS declares"""
    device_type = eds_default(eds, 0x1000)
    exchange(drive, [
        (TX, h("40 00 10 00 00 00 00 00")),
        (RX, h("43 00 10 00") + struct.pack("<I", device_type)),
    ])
    count = drive.tester.read_int(drive.node, 0x1018, 0)
    assert 1 <= count <= 4, f"0x1018:00 = {count}, expected 1..4"
    for sub in range(1, min(count, 3) + 1):
        expected = eds_default(eds, 0x1018, sub)
        exchange(drive, [
            (TX, h("40 18 10") + bytes([sub]) + bytes(4)),
            (RX, h("43 18 10") + bytes([sub]) + struct.pack("<I", expected)),
        ])


@clause(Clause.SDO_EXPEDITED)
def test_expedited_download_and_upload(drive: DriveProbe) -> None:
    """expedited download of 0x1017 (2 bytes), read back expedited"""
    original = drive.tester.read_int(drive.node, HEARTBEAT_TIME)
    try:
        exchange(drive, [
            (TX, h("2B 17 10 00 96 00 00 00")),  # 150 ms
            (RX, h("60 17 10 00 00 00 00 00")),
            (TX, h("40 17 10 00 00 00 00 00")),
            (RX, h("4B 17 10 00 96 00 00 00")),
            (TX, h("2B 17 10 00") + struct.pack("<H", original) + bytes(2)),
            (RX, h("60 17 10 00 00 00 00 00")),
        ])
    finally:
        drive.tester.write_int(drive.node, HEARTBEAT_TIME, 0, original, 2)


@clause(Clause.SDO_SEGMENTED)
def test_segmented_upload_and_download(drive: DriveProbe, eds: canopen.ObjectDictionary) -> None:
    """segmented upload of 0x1008 (device name), segmented download of 0x1017"""
    tester = drive.tester
    device_name = eds[0x1008]
    assert isinstance(device_name, canopen.objectdictionary.ODVariable)
    name = device_name.default
    assert isinstance(name, str) and len(name) > 4, "the EDS's 0x1008 is not a string longer than 4 bytes"
    raw = name.encode()
    table: list[tuple[str, bytes]] = [
        (TX, h("40 08 10 00 00 00 00 00")),
        (RX, h("41 08 10 00") + struct.pack("<I", len(raw))),
    ]
    toggle = 0
    for offset in range(0, len(raw), 7):
        chunk = raw[offset:offset + 7]
        last = offset + 7 >= len(raw)
        table.append((TX, bytes([0x60 | toggle]) + bytes(7)))
        table.append((RX, bytes([toggle | (7 - len(chunk)) << 1 | int(last)]) + chunk.ljust(7, b"\0")))
        toggle ^= 0x10
    exchange(drive, table)
    original = tester.read_int(drive.node, HEARTBEAT_TIME)
    try:
        exchange(drive, [
            (TX, h("21 17 10 00 02 00 00 00")),  # initiate segmented, size indicated: 2 bytes
            (RX, h("60 17 10 00 00 00 00 00")),
            (TX, h("0B 78 00 00 00 00 00 00")),  # toggle 0, 5 bytes unused, last: 120 ms
            (RX, h("20 00 00 00 00 00 00 00")),
            (TX, h("40 17 10 00 00 00 00 00")),
            (RX, h("4B 17 10 00 78 00 00 00")),
        ])
    finally:
        tester.write_int(drive.node, HEARTBEAT_TIME, 0, original, 2)


@clause(Clause.SDO_TOGGLE)
def test_wrong_toggle_bit_aborts(drive: DriveProbe) -> None:
    """a segment with the toggle bit of the previous one is aborted with 0x05030000"""
    initiate = drive.tester.sdo(drive.node, h("40 08 10 00 00 00 00 00"))
    assert initiate[0] & 0xE3 == 0x41, f"segmented upload initiate of 0x1008: {initiate.hex(' ')}"
    first = drive.tester.sdo(drive.node, h("60 00 00 00 00 00 00 00"))
    assert first[0] & 0xE0 == 0x00, f"first upload segment: {first.hex(' ')}"
    if first[0] & 0x01:
        pytest.skip("0x1008 fits one segment: no second segment to send with a wrong toggle")
    reply = drive.tester.sdo(drive.node, h("60 00 00 00 00 00 00 00"))  # toggle 0 again: wrong
    abort = abort_of(reply)
    assert abort is not None and abort.code == TOGGLE, f"RX {reply.hex(' ')}, expected abort 0x{TOGGLE:08X}"


# (what, TX request, abort codes CiA 301 Table 22 allows for it)
ABORTS = [
    ("no object 0x1234", h("40 34 12 00 00 00 00 00"), {NO_OBJECT}),
    ("no subindex 0x1018:09", h("40 18 10 09 00 00 00 00"), {NO_SUBINDEX}),
    ("write the const 0x1000", h("23 00 10 00 00 00 00 00"), {READ_ONLY}),
    ("write the read-only 0x1001", h("2F 01 10 00 00 00 00 00"), {READ_ONLY}),
    ("write 4 bytes into the UNSIGNED16 0x1017", h("23 17 10 00 64 00 00 00"), {LENGTH, TOO_LONG}),
    ("write 1 byte into the UNSIGNED16 0x1017", h("2F 17 10 00 64 00 00 00"), {LENGTH, TOO_SHORT}),
    ("segmented write of 4 bytes into 0x1017", h("21 17 10 00 04 00 00 00"), {LENGTH, TOO_LONG}),
]


@pytest.mark.parametrize(("what", "request_", "codes"), ABORTS, ids=[a[0].replace(" ", "-") for a in ABORTS])
@clause(Clause.SDO_ABORT_CODES)
def test_abort_code(drive: DriveProbe, what: str, request_: bytes, codes: set[int]) -> None:
    """the abort code for a missing object or subindex, a read-only object, a wrong length"""
    reply = drive.tester.sdo(drive.node, request_)
    abort = abort_of(reply)
    expected = " or ".join(f"0x{c:08X}" for c in sorted(codes))
    assert abort is not None, f"{what}: RX {reply.hex(' ')}, expected an abort {expected}"
    assert (abort.index, abort.subindex) == struct.unpack_from("<HB", request_, 1), (
        f"{what}: the abort names 0x{abort.index:04X}:{abort.subindex:02X}, not the requested object")
    assert abort.code in codes, f"{what}: abort 0x{abort.code:08X}, expected {expected}"
