"""SDO protocol rules and abort codes (CiA 301 §7.2.4, Table 22) beyond the basic transfers of
test_sdo.py: command specifiers, access, value ranges from the EDS limits, size indication, an open
transfer superseded, aborted by the client, timed out by the server (block transfer: test_sdo_block.py).
The objects come from the EDS (a write-only one, the limited ones, a missing index)."""

from __future__ import annotations

import struct

import canopen
import pytest
from canopen.objectdictionary import ODVariable

from hil.canopen.errors import AbortCode
from hil.canopen.protocol import (
    SDO_EXPEDITED,
    SDO_SIZE_INDICATED,
    ClientCommand,
    ServerCommand,
    sdo_initiate,
    sdo_segment,
    sdo_specifier,
)
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import (
    Code,
    readable,
    size_of,
    variables,
    writable,
)
from hil.conformance.probe import HEARTBEAT_TIME, DriveProbe
from hil.conformance.tester import SDO_FRAME, SDO_TX_BASE, CheckTimeout, SdoAborted, abort_of, limit

pytestmark = pytest.mark.hil_profile("drive")

UPLOAD = sdo_initiate(ClientCommand.INITIATE_UPLOAD)
DEVICE_NAME = 0x1008  # a string longer than one expedited transfer (segmented), CiA 301 §7.5.2
DEVICE_TYPE = 0x1000
UNKNOWN_SPECIFIER = 7  # ccs 7: not defined by CiA 301
FLOATS = canopen.objectdictionary.datatypes.FLOAT_TYPES


def request(command: int, index: int = 0, subindex: int = 0, data: bytes = b"") -> bytes:
    return SDO_FRAME.pack(command, index, subindex, data.ljust(4, b"\0"))


def expect_abort(drive: DriveProbe, sent: bytes, codes: set[int], what: str) -> None:
    reply = drive.tester.sdo(drive.node, sent)
    abort = abort_of(reply)
    wanted = " or ".join(f"0x{c:08X}" for c in sorted(codes))
    assert abort is not None, f"{what}: TX {sent.hex(' ')} RX {reply.hex(' ')}, expected abort {wanted}"
    assert abort.code in codes, f"{what}: TX {sent.hex(' ')} abort 0x{abort.code:08X}, expected {wanted}"


SPECIFIERS = [
    ("ccs-7", bytes([UNKNOWN_SPECIFIER << 5]) + bytes(7), "command specifier 7 (undefined)"),
    ("upload-segment-alone", bytes([sdo_segment(ClientCommand.UPLOAD_SEGMENT, 0)]) + bytes(7),
     "an upload segment without an initiate"),
    ("download-segment-alone", bytes([sdo_segment(ClientCommand.DOWNLOAD_SEGMENT, 0, 0, True)]) + bytes(7),
     "a download segment without an initiate"),
]


@pytest.mark.parametrize(("sent", "what"), [s[1:] for s in SPECIFIERS], ids=[s[0] for s in SPECIFIERS])
@clause(Clause.SDO_COMMAND_SPECIFIER)
def test_bad_command_specifier(drive: DriveProbe, sent: bytes, what: str) -> None:
    """an undefined command specifier, or a segment outside a transfer: abort 0x05040001"""
    expect_abort(drive, sent, {AbortCode.COMMAND_SPECIFIER}, what)


def _first(eds: canopen.ObjectDictionary, want: str) -> ODVariable | None:
    for index in sorted(eds):
        for var in variables(eds, index):
            if want == "wo" and not readable(var):
                return var
    return None


@clause(Clause.SDO_ACCESS)
def test_read_write_only(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """upload of a write-only object (the EDS's first): abort 0x06010001"""
    var = _first(node_eds, "wo")
    if var is None:
        pytest.skip("the EDS declares no write-only object")
    expect_abort(drive, request(UPLOAD, var.index, var.subindex), {AbortCode.WRITE_ONLY},
                 f"upload of the write-only 0x{var.index:04X}:{var.subindex:02X}")


@clause(Clause.SDO_ACCESS)
def test_download_to_missing_object(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> None:
    """download into an index the EDS lacks: 0x06020000; into subindex 1 of a VAR: 0x06090011"""
    missing = next(i for i in range(0x1001, 0x2000) if i not in node_eds)
    command = sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, 1)
    expect_abort(drive, request(command, missing, 0, b"\1"), {AbortCode.NO_OBJECT},
                 f"download into 0x{missing:04X} (not in the EDS)")
    expect_abort(drive, request(command, HEARTBEAT_TIME, 1, b"\1"), {AbortCode.NO_SUBINDEX, AbortCode.NO_OBJECT},
                 "download into 0x1017:01 (a VAR has subindex 0 only)")


def _limited(eds: canopen.ObjectDictionary) -> list[ODVariable]:
    """The readable and writable integer objects of up to 4 bytes with a LowLimit or HighLimit."""
    return [var for index in sorted(eds) for var in variables(eds, index)
            if writable(var) and readable(var) and var.data_type not in FLOATS and (size_of(var) or 9) <= 4
            and (var.min is not None or var.max is not None)]


def _type_range(var: ODVariable) -> tuple[int, int]:
    size = size_of(var) or 4
    signed = var.data_type in canopen.objectdictionary.datatypes.SIGNED_TYPES
    return (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1) if signed else (0, (1 << (8 * size)) - 1)


@pytest.mark.parametrize("side", ["below", "above"])
@clause(Clause.SDO_VALUE_RANGE)
def test_value_outside_the_limits(drive: DriveProbe, node_eds: canopen.ObjectDictionary, side: str) -> None:
    """every object with EDS limits: a value just outside them is refused (0x06090030 / 31 / 32)"""
    tester = drive.tester
    cases = []
    for var in _limited(node_eds):
        low, high = _type_range(var)
        if side == "below" and var.min is not None and var.min > low:
            cases.append((var, var.min - 1, {AbortCode.VALUE_RANGE, Code.VALUE_TOO_LOW}))
        if side == "above" and var.max is not None and var.max < high:
            cases.append((var, var.max + 1, {AbortCode.VALUE_RANGE, Code.VALUE_TOO_HIGH}))
    if not cases:
        pytest.skip(f"no object of the EDS has a limit with a value {side} it")
    problems = []
    for var, value, codes in cases:
        name = f"0x{var.index:04X}:{var.subindex:02X} {var.name}"
        original = tester.upload(drive.node, var.index, var.subindex)
        try:
            tester.download(drive.node, var.index, var.subindex, var.encode_raw(value))
            problems.append(f"{name} took {value} (limits {var.min}..{var.max})")
            tester.download(drive.node, var.index, var.subindex, original)
        except SdoAborted as exc:
            if exc.code not in codes:
                problems.append(f"{name} = {value}: abort 0x{exc.code:08X}, expected 0x06090030 or the "
                                f"{'too low' if side == 'below' else 'too high'} code")
    assert not problems, "; ".join(problems)


def _segmented_write(drive: DriveProbe, announced: int, data: bytes) -> bytes:
    """A segmented download into 0x1017 announcing ``announced`` bytes and delivering ``data``: the last answer."""
    command = sdo_initiate(ClientCommand.INITIATE_DOWNLOAD) | SDO_SIZE_INDICATED
    reply = drive.tester.sdo(drive.node, request(command, HEARTBEAT_TIME, 0, struct.pack("<I", announced)))
    if abort_of(reply) is not None:
        return reply
    last = sdo_segment(ClientCommand.DOWNLOAD_SEGMENT, 0, 7 - len(data), True)
    return drive.tester.sdo(drive.node, bytes([last]) + data.ljust(7, b"\0"))


@pytest.mark.parametrize(("delivered", "code"), [(3, AbortCode.LENGTH_TOO_HIGH), (1, AbortCode.LENGTH_TOO_LOW)],
                         ids=["more", "fewer"])
@clause(Clause.SDO_SIZE)
def test_segmented_size_indication(drive: DriveProbe, delivered: int, code: AbortCode) -> None:
    """a segmented download of 2 announced bytes into 0x1017 delivering more / fewer: the length aborts"""
    original = drive.tester.read_int(drive.node, HEARTBEAT_TIME)
    try:
        reply = _segmented_write(drive, 2, bytes(range(100, 100 + delivered)))
        abort = abort_of(reply)
        assert abort is not None, f"{delivered} bytes for 2 announced: RX {reply.hex(' ')}, expected an abort"
        assert abort.code in (code, AbortCode.LENGTH_MISMATCH), (
            f"{delivered} bytes for 2 announced: abort 0x{abort.code:08X}, expected 0x{code:08X} (or 0x06070010)")
    finally:
        drive.tester.write_int(drive.node, HEARTBEAT_TIME, 0, original, 2)
    assert drive.tester.read_int(drive.node, HEARTBEAT_TIME) == original


@clause(Clause.SDO_TOGGLE)
def test_download_toggle_error(drive: DriveProbe) -> None:
    """a segmented download whose first segment has toggle 1: abort 0x05030000, the object unchanged"""
    original = drive.tester.read_int(drive.node, HEARTBEAT_TIME)
    command = sdo_initiate(ClientCommand.INITIATE_DOWNLOAD) | SDO_SIZE_INDICATED
    reply = drive.tester.sdo(drive.node, request(command, HEARTBEAT_TIME, 0, struct.pack("<I", 2)))
    assert reply[0] == sdo_initiate(ServerCommand.INITIATE_DOWNLOAD), f"initiate: RX {reply.hex(' ')}"
    wrong = bytes([sdo_segment(ClientCommand.DOWNLOAD_SEGMENT, 1, 5, True), 0x2C, 0x01]) + bytes(5)
    expect_abort(drive, wrong, {AbortCode.TOGGLE_BIT}, "first download segment with toggle 1")
    assert drive.tester.read_int(drive.node, HEARTBEAT_TIME) == original, "0x1017 written by an aborted transfer"


def _open_upload(drive: DriveProbe) -> None:
    reply = drive.tester.sdo(drive.node, request(UPLOAD, DEVICE_NAME))
    if reply[0] & SDO_EXPEDITED or sdo_specifier(reply[0]) != ServerCommand.INITIATE_UPLOAD:
        pytest.skip(f"0x1008 is not uploaded segmented (RX {reply.hex(' ')}): no open transfer to test with")


@clause(Clause.SDO_PROTOCOL)
def test_new_initiate_ends_open_transfer(drive: DriveProbe) -> None:
    """a segmented upload left open, then an initiate upload of 0x1000: answered at once (expedited)"""
    _open_upload(drive)
    reply = drive.tester.sdo(drive.node, request(UPLOAD, DEVICE_TYPE))
    assert abort_of(reply) is None and struct.unpack_from("<HB", reply, 1) == (DEVICE_TYPE, 0), (
        f"initiate upload of 0x1000 during an open upload: RX {reply.hex(' ')}")


@clause(Clause.SDO_PROTOCOL)
def test_client_abort_gets_no_answer(drive: DriveProbe) -> None:
    """a client abort during a segmented upload: no answer; the next upload is served"""
    _open_upload(drive)
    tester = drive.tester
    start = tester.mark()
    tester.abort_transfer(drive.node, DEVICE_NAME, 0, AbortCode.GENERAL)
    answers = tester.quiet(limit(0.3), tester.is_id(SDO_TX_BASE + drive.node), since=start)
    assert not answers, f"the server answered a client abort: {[bytes(m.data).hex(' ') for m in answers]}"
    segment = drive.tester.sdo(drive.node, bytes([sdo_segment(ClientCommand.UPLOAD_SEGMENT, 0)]) + bytes(7))
    assert abort_of(segment) is not None, f"an upload segment after the abort was served: {segment.hex(' ')}"
    assert drive.tester.read_int(drive.node, DEVICE_TYPE) >= 0


@clause(Clause.SDO_PROTOCOL)
def test_server_times_out_open_transfer(drive: DriveProbe) -> None:
    """a segmented upload left open: the server aborts it with 0x05040000 (its timeout is its own)"""
    _open_upload(drive)
    tester = drive.tester
    start = tester.mark()
    try:
        _, msg = tester.wait_for(tester.is_id(SDO_TX_BASE + drive.node), limit(3.0), start, "the timeout abort")
    except CheckTimeout:
        pytest.skip("no abort within 3 s: the server keeps an open transfer (a timeout is not required)")
    abort = abort_of(bytes(msg.data))
    assert abort is not None and abort.code == AbortCode.TIMEOUT, (
        f"unsolicited answer to an open upload: RX {bytes(msg.data).hex(' ')}, expected abort 0x05040000")
