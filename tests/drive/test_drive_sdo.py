"""SDO server, NMT slave, heartbeat and PDO rules as byte tables on the wire (node id 1)."""

from __future__ import annotations

import struct

import pytest
from drive_support import Wire

from hil.canopen.errors import AbortCode
from hil.canopen.protocol import sdo_crc
from hil.servo_drive.objects import Mode

MODE0 = int(Mode.NO_MODE)  # 0x6061 after power on (the analog command)


def req(command: int, index: int, sub: int, data: bytes = b"") -> bytes:
    return struct.pack("<BHB", command, index, sub) + data.ljust(4, b"\0")


def abort(index: int, sub: int, code: int) -> bytes:
    return struct.pack("<BHBI", 0x80, index, sub, code)


# (request, expected response)
ABORTS = [
    (req(0x40, 0x1234, 0), abort(0x1234, 0, 0x06020000)),  # object does not exist
    (req(0x40, 0x1018, 9), abort(0x1018, 9, 0x06090011)),  # subindex does not exist
    (req(0x2B, 0x6041, 0, b"\x06\x00"), abort(0x6041, 0, 0x06010002)),  # read-only
    (req(0x23, 0x1000, 0, b"\0\0\0\0"), abort(0x1000, 0, 0x06010002)),  # const
    (req(0x40, 0x2110, 1), abort(0x2110, 1, 0x06010001)),  # write-only
    (req(0x23, 0x6040, 0, b"\x06\0\0\0"), abort(0x6040, 0, 0x06070012)),  # 4 bytes into UNSIGNED16
    (req(0x2F, 0x6040, 0, b"\x06"), abort(0x6040, 0, 0x06070013)),  # 1 byte into UNSIGNED16
    (req(0x2B, 0x2100, 0, struct.pack("<h", 3000)), abort(0x2100, 0, 0x06090030)),  # beyond the 12-bit code
    (req(0x2F, 0x6060, 0, b"\x05"), abort(0x6060, 0, 0x06090030)),  # unsupported mode
    (req(0x2F, 0x1600, 1, b"\0"), abort(0x1600, 1, 0x06070013)),
    (req(0x23, 0x1600, 1, b"\0\0\0\0"), abort(0x1600, 1, 0x08000022)),  # mapping of a valid PDO
    (req(0xE0, 0x6041, 0), abort(0x6041, 0, 0x05040001)),  # command specifier 7
    (req(0xC0, 0x6041, 0), abort(0x6041, 0, 0x06010002)),  # block download into a read-only object
    (req(0xC6, 0x1017, 0, struct.pack("<I", 4)), abort(0x1017, 0, 0x06070010)),  # block: 4 bytes for 2
    (req(0xA4, 0x1008, 0, bytes([0, 0])), abort(0x1008, 0, 0x05040002)),  # block upload, blksize 0
    (req(0xA4, 0x1008, 0, bytes([128, 0])), abort(0x1008, 0, 0x05040002)),  # block upload, blksize 128
    (req(0xA3, 0x1008, 0), abort(0x1008, 0, 0x05040001)),  # block upload start without an initiate
    (req(0xC1, 0x1017, 0), abort(0x1017, 0, 0x05040001)),  # block download end without an initiate
    (req(0x00, 0x0000, 0), abort(0x0000, 0, 0x05040001)),  # download segment without initiate
    (req(0x60, 0x0000, 0), abort(0x0000, 0, 0x05040001)),  # upload segment without initiate
]


@pytest.mark.parametrize(("request_", "response"), ABORTS)
def test_abort_codes(wire: Wire, request_: bytes, response: bytes) -> None:
    assert wire.sdo(request_) == response


def test_short_request_is_answered_with_an_abort(wire: Wire) -> None:
    assert wire.sdo(b"\x40\x41\x60") == abort(0x6041, 0, AbortCode.COMMAND_SPECIFIER)
    assert wire.node.sdo.counters.malformed == 1


def test_expedited_upload_and_download(wire: Wire) -> None:
    assert wire.sdo(req(0x40, 0x1017, 0)) == req(0x4B, 0x1017, 0, b"\x64\x00")  # 100 ms
    assert wire.sdo(req(0x2B, 0x1017, 0, b"\xc8\x00")) == req(0x60, 0x1017, 0)
    assert wire.sdo(req(0x40, 0x1017, 0)) == req(0x4B, 0x1017, 0, b"\xc8\x00")
    assert wire.sdo(req(0x22, 0x1017, 0, b"\x32\x00\xff\xff")) == req(0x60, 0x1017, 0)  # size not indicated
    assert wire.sdo(req(0x40, 0x1017, 0)) == req(0x4B, 0x1017, 0, b"\x32\x00")


def test_segmented_upload(wire: Wire) -> None:
    name = b"hil CSA12-class AC servo drive"
    assert wire.sdo(req(0x40, 0x1008, 0)) == req(0x41, 0x1008, 0, struct.pack("<I", len(name)))
    got, toggle = b"", 0
    while True:
        reply = wire.sdo(bytes([0x60 | toggle << 4]) + bytes(7))
        assert reply[0] >> 5 == 0 and (reply[0] >> 4) & 1 == toggle
        unused = (reply[0] >> 1) & 7
        got += reply[1 : 8 - unused]
        toggle ^= 1
        if reply[0] & 1:
            break
    assert got == name


def test_upload_toggle_error(wire: Wire) -> None:
    wire.sdo(req(0x40, 0x1008, 0))
    assert wire.sdo(bytes([0x70]) + bytes(7)) == abort(0x1008, 0, 0x05030000)


def test_segmented_download(wire: Wire) -> None:
    assert wire.sdo(req(0x21, 0x6040, 0, struct.pack("<I", 2))) == req(0x60, 0x6040, 0)
    # one segment, 2 bytes (5 unused), last
    assert wire.sdo(bytes([0x0B, 0x06, 0x00]) + bytes(5)) == bytes([0x20]) + bytes(7)
    assert wire.statusword() & 0x6F == 0x21  # the controlword 0x0006 arrived: READY TO SWITCH ON


def test_segmented_download_wrong_length_and_toggle(wire: Wire) -> None:
    # a size announced that does not fit the object: refused at once
    assert wire.sdo(req(0x21, 0x6040, 0, struct.pack("<I", 3))) == abort(0x6040, 0, 0x06070010)
    # no size announced: the data decide, too short / too long
    assert wire.sdo(req(0x20, 0x6040, 0)) == req(0x60, 0x6040, 0)
    assert wire.sdo(bytes([0x0D, 0x06]) + bytes(6)) == abort(0x6040, 0, 0x06070013)
    assert wire.sdo(req(0x20, 0x6040, 0)) == req(0x60, 0x6040, 0)
    assert wire.sdo(bytes([0x09, 0x06, 0, 0]) + bytes(4)) == abort(0x6040, 0, 0x06070012)
    # a string object takes what comes (its declared access decides: 0x1008 is const)
    assert wire.sdo(req(0x21, 0x1008, 0, struct.pack("<I", 3))) == abort(0x1008, 0, 0x06010002)
    assert wire.sdo(req(0x21, 0x6040, 0, struct.pack("<I", 2))) == req(0x60, 0x6040, 0)
    assert wire.sdo(bytes([0x1B, 0x06, 0x00]) + bytes(5)) == abort(0x6040, 0, 0x05030000)


def test_segmented_transfer_times_out(wire: Wire) -> None:
    wire.sdo(req(0x40, 0x1008, 0))
    wire.now += 2.0
    before = len(wire.sent)
    wire.node.poll(wire.now)
    assert [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x581] == [abort(0x1008, 0, 0x05040000)]
    assert wire.sdo(bytes([0x60]) + bytes(7)) == abort(0, 0, 0x05040001)  # the transfer is gone


def test_client_abort_ends_transfer_silently(wire: Wire) -> None:
    wire.sdo(req(0x40, 0x1008, 0))
    assert wire.frame(0x601, abort(0x1008, 0, 0x05040000)) == []
    assert not wire.node.sdo.busy


NAME = b"hil CSA12-class AC servo drive"  # 0x1008: 30 bytes, 5 segments


def block_upload_frames(wire: Wire, request_: bytes) -> list[bytes]:
    """Send one block upload request; every frame the drive sends for it (a sub-block goes out one
    segment per poll, at once)."""
    frames = [bytes(m.data) for m in wire.frame(0x601, request_) if m.arbitration_id == 0x581]
    while wire.node.sdo.deadline is not None and wire.node.sdo.deadline <= wire.now:
        start = len(wire.sent)
        wire.node.poll(wire.now)
        frames += [bytes(m.data) for m in wire.sent[start:] if m.arbitration_id == 0x581]
    return frames


def test_block_upload_with_crc(wire: Wire) -> None:
    # initiate: cc, blksize 127, pst 0 -> scs 6, sc, s, the size
    assert block_upload_frames(wire, req(0xA4, 0x1008, 0, bytes([127, 0]))) == [
        req(0xC6, 0x1008, 0, struct.pack("<I", len(NAME)))]
    segments = block_upload_frames(wire, bytes([0xA3]) + bytes(7))  # start
    assert [s[0] for s in segments] == [1, 2, 3, 4, 0x85]
    assert b"".join(s[1:] for s in segments)[: len(NAME)] == NAME
    end = block_upload_frames(wire, bytes([0xA2, 5, 127]) + bytes(5))  # all 5 acknowledged
    assert end == [bytes([0xC1 | 5 << 2]) + sdo_crc(NAME).to_bytes(2, "little") + bytes(5)]  # 5 bytes unused
    assert block_upload_frames(wire, bytes([0xA1]) + bytes(7)) == []  # the client's end: no answer
    assert not wire.node.sdo.busy


def test_block_upload_small_blocks_repeat_and_no_crc(wire: Wire) -> None:
    assert block_upload_frames(wire, req(0xA0, 0x1008, 0, bytes([2, 0])))[0] == req(
        0xC2, 0x1008, 0, struct.pack("<I", len(NAME)))  # no sc: the client has no CRC
    first = block_upload_frames(wire, bytes([0xA3]) + bytes(7))
    assert [s[0] for s in first] == [1, 2]
    again = block_upload_frames(wire, bytes([0xA2, 1, 3]) + bytes(5))  # segment 2 lost; blksize 3 from now
    assert [s[0] for s in again] == [1, 2, 3] and again[0][1:] == first[1][1:]
    last = block_upload_frames(wire, bytes([0xA2, 3, 3]) + bytes(5))
    assert [s[0] for s in last] == [0x81] and last[0][1:3] == NAME[28:]
    end = block_upload_frames(wire, bytes([0xA2, 1, 3]) + bytes(5))
    assert end == [bytes([0xC1 | 5 << 2]) + bytes(7)]  # no CRC: the client did not ask for it
    assert block_upload_frames(wire, bytes([0xA2, 4, 3]) + bytes(5)) == [abort(0x1008, 0, 0x05040001)]


def test_block_upload_errors(wire: Wire) -> None:
    block_upload_frames(wire, req(0xA4, 0x1008, 0, bytes([127, 0])))
    block_upload_frames(wire, bytes([0xA3]) + bytes(7))
    assert block_upload_frames(wire, bytes([0xA2, 6, 127]) + bytes(5)) == [abort(0x1008, 0, 0x05040003)]  # 5 sent
    block_upload_frames(wire, req(0xA4, 0x1008, 0, bytes([127, 0])))
    block_upload_frames(wire, bytes([0xA3]) + bytes(7))
    assert block_upload_frames(wire, bytes([0xA2, 5, 0]) + bytes(5)) == [abort(0x1008, 0, 0x05040002)]
    # the protocol switch threshold: 30 bytes within pst 40 -> a segmented upload's initiate
    assert block_upload_frames(wire, req(0xA4, 0x1008, 0, bytes([127, 40]))) == [
        req(0x41, 0x1008, 0, struct.pack("<I", len(NAME)))]
    assert block_upload_frames(wire, req(0xA4, 0x1017, 0, bytes([127, 4]))) == [req(0x4B, 0x1017, 0, b"\x64\x00")]


def test_block_upload_times_out(wire: Wire) -> None:
    block_upload_frames(wire, req(0xA4, 0x1008, 0, bytes([127, 0])))
    block_upload_frames(wire, bytes([0xA3]) + bytes(7))
    wire.now += 2.0
    before = len(wire.sent)
    wire.node.poll(wire.now)
    assert [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x581] == [abort(0x1008, 0, 0x05040000)]
    assert not wire.node.sdo.busy


def block_download(wire: Wire, data: bytes, crc: int | None, blksize_asked: int = 127) -> list[bytes]:
    """A block download of ``data`` into 0x1017 (size indicated, CRC if not None): every answer."""
    command = 0xC2 | (0x04 if crc is not None else 0)
    answers = [wire.sdo(req(command, 0x1017, 0, struct.pack("<I", len(data))))]
    assert answers[0] == req(0xA0 | command & 0x04, 0x1017, 0, bytes([blksize_asked]))  # sc only with cc
    segments = [data[i : i + 7] for i in range(0, max(len(data), 1), 7)]
    for n, chunk in enumerate(segments, 1):
        answers += [bytes(m.data) for m in wire.frame(0x601, bytes([n | (0x80 if n == len(segments) else 0)])
                                                      + chunk.ljust(7, b"\0")) if m.arbitration_id == 0x581]
    unused = 7 - len(segments[-1])
    answers.append(wire.sdo(bytes([0xC1 | unused << 2]) + (crc or 0).to_bytes(2, "little") + bytes(5)))
    return answers


def test_block_download(wire: Wire) -> None:
    assert block_download(wire, b"\xc8\x00", sdo_crc(b"\xc8\x00"))[1:] == [
        bytes([0xA2, 1, 127]) + bytes(5), bytes([0xA1]) + bytes(7)]
    assert wire.read(0x1017) == req(0x4B, 0x1017, 0, b"\xc8\x00")
    assert block_download(wire, b"\x32\x00", None)[-1] == bytes([0xA1]) + bytes(7)  # no CRC: none checked
    assert wire.read(0x1017) == req(0x4B, 0x1017, 0, b"\x32\x00")


def test_block_download_wrong_crc_and_lengths(wire: Wire) -> None:
    assert block_download(wire, b"\xc8\x00", sdo_crc(b"\xc8\x01"))[-1] == abort(0x1017, 0, 0x05040004)
    assert wire.read(0x1017) == req(0x4B, 0x1017, 0, b"\x64\x00")  # unchanged
    # 2 bytes announced, 3 delivered (n says 4 unused of 7)
    assert wire.sdo(req(0xC2, 0x1017, 0, struct.pack("<I", 2)))[0] == 0xA0
    assert wire.sdo(bytes([0x81, 1, 2, 3]) + bytes(4)) == bytes([0xA2, 1, 127]) + bytes(5)
    assert wire.sdo(bytes([0xC1 | 4 << 2]) + bytes(7)) == abort(0x1017, 0, 0x06070012)


def test_block_download_sequence_errors(wire: Wire) -> None:
    assert wire.sdo(req(0xC2, 0x1017, 0, struct.pack("<I", 2)))[0] == 0xA0
    # segment 2 first (1 lost): the sub-block ends, the answer acknowledges 0; later ones of it are ignored
    assert wire.sdo(bytes([0x02, 1, 2]) + bytes(5)) == bytes([0xA2, 0, 127]) + bytes(5)
    assert wire.frame(0x601, bytes([0x83, 1, 2]) + bytes(5)) == []
    assert wire.sdo(bytes([0x81, 0x2C, 0x01]) + bytes(5)) == bytes([0xA2, 1, 127]) + bytes(5)  # the repeat
    assert wire.sdo(bytes([0xC1 | 5 << 2]) + bytes(7)) == bytes([0xA1]) + bytes(7)
    assert wire.read(0x1017) == req(0x4B, 0x1017, 0, b"\x2c\x01")  # 300 ms
    assert wire.sdo(req(0xC2, 0x1017, 0, struct.pack("<I", 2)))[0] == 0xA0
    assert wire.sdo(bytes([0x00, 1, 2]) + bytes(5)) == abort(0x1017, 0, 0x05040003)  # seqno 0
    # a client abort during a sub-block: 0x80 exactly; no answer, the transfer is gone
    assert wire.sdo(req(0xC2, 0x1017, 0, struct.pack("<I", 2)))[0] == 0xA0
    assert wire.frame(0x601, abort(0x1017, 0, 0x08000000)) == []
    assert not wire.node.sdo.busy


def test_block_download_times_out(wire: Wire) -> None:
    assert wire.sdo(req(0xC2, 0x1017, 0, struct.pack("<I", 2)))[0] == 0xA0
    wire.now += 2.0
    before = len(wire.sent)
    wire.node.poll(wire.now)
    assert [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x581] == [abort(0x1017, 0, 0x05040000)]


def test_nmt_states_and_heartbeat(wire: Wire) -> None:
    node = wire.node
    wire.now = 0.1
    before = len(wire.sent)
    node.poll(wire.now)
    assert [(m.arbitration_id, bytes(m.data)) for m in wire.sent[before:]] == [(0x701, b"\x7f")]  # pre-operational
    wire.nmt(0x01)
    wire.now = 0.2
    before = len(wire.sent)
    node.poll(wire.now)
    out = wire.sent[before:]
    assert [(m.arbitration_id, bytes(m.data)) for m in out if m.arbitration_id == 0x701] == [(0x701, b"\x05")]
    # the statusword's 100 ms timer; TPDO3/4 (type 254) start with the first SYNC, and none came
    assert sorted(m.arbitration_id for m in out if m.arbitration_id != 0x701) == [0x281]
    wire.nmt(0x02)  # stopped: no SDO answer
    assert wire.frame(0x601, req(0x40, 0x1000, 0)) == []
    wire.now = 0.31
    before = len(wire.sent)
    node.poll(wire.now)
    assert [(m.arbitration_id, bytes(m.data)) for m in wire.sent[before:]] == [(0x701, b"\x04")]
    wire.nmt(0x80)
    assert wire.read(0x1000) == req(0x43, 0x1000, 0, struct.pack("<I", 0x00020192))


def test_nmt_for_other_nodes_and_malformed(wire: Wire) -> None:
    assert wire.frame(0x000, [0x01, 0x05]) == []  # another node
    assert wire.node.nmt.name == "PRE_OPERATIONAL"
    wire.frame(0x000, [0x01])  # too short
    wire.frame(0x000, [0x99, 0x01])  # unknown command
    assert wire.node.counters.bad_frames == 2


def test_reset_communication_and_reset_node(wire: Wire) -> None:
    wire.write(0x1017, 0, b"\xe8\x03")
    wire.write(0x2007, 0, struct.pack("<f", 4000.0))
    out = wire.nmt(0x82)  # reset communication: comm objects back, boot-up
    assert [(m.arbitration_id, bytes(m.data)) for m in out] == [(0x701, b"\x00")]
    assert wire.read(0x1017)[4:6] == b"\x64\x00"
    assert wire.read(0x1018, 4)[4:8] == (1).to_bytes(4, "little")  # the serial (axis) survives
    assert wire.read(0x2007)[4:8] == struct.pack("<f", 4000.0)
    out = wire.nmt(0x81)  # reset node: everything back
    assert [(m.arbitration_id, bytes(m.data)) for m in out] == [(0x701, b"\x00")]
    assert wire.read(0x2007)[4:8] == struct.pack("<f", 5500.0)


def test_pdo_remap_procedure_bytes(wire: Wire) -> None:
    # TPDO4 (0x1803/0x1A03): valid by default, so a mapping write is refused until bit 31 is set
    assert wire.sdo(req(0x2F, 0x1A03, 0, b"\x00")) == abort(0x1A03, 0, 0x08000022)
    assert wire.sdo(req(0x23, 0x1803, 1, struct.pack("<I", 0x80000481))) == req(0x60, 0x1803, 1)
    # map statusword + current actual mA, every 2nd SYNC
    assert wire.sdo(req(0x2F, 0x1A03, 0, b"\x00")) == req(0x60, 0x1A03, 0)
    assert wire.sdo(req(0x23, 0x1A03, 1, struct.pack("<I", 0x60410010))) == req(0x60, 0x1A03, 1)
    assert wire.sdo(req(0x23, 0x1A03, 2, struct.pack("<I", 0x21020010))) == req(0x60, 0x1A03, 2)
    assert wire.sdo(req(0x23, 0x1A03, 3, struct.pack("<I", 0x12340010))) == abort(0x1A03, 3, 0x06020000)
    assert wire.sdo(req(0x23, 0x1A03, 3, struct.pack("<I", 0x20000020))) == abort(0x1A03, 3, 0x06040041)
    assert wire.sdo(req(0x23, 0x1A03, 3, struct.pack("<I", 0x60410020))) == abort(0x1A03, 3, 0x06040043)
    assert wire.sdo(req(0x2F, 0x1A03, 0, b"\x02")) == req(0x60, 0x1A03, 0)
    assert wire.sdo(req(0x23, 0x1A03, 1, struct.pack("<I", 0x60410010))) == abort(0x1A03, 1, 0x08000022)
    assert wire.sdo(req(0x2F, 0x1803, 2, b"\x02")) == req(0x60, 0x1803, 2)
    assert wire.sdo(req(0x2F, 0x1803, 2, b"\xfc")) == abort(0x1803, 2, 0x06090030)  # RTR-only type
    assert wire.sdo(req(0x23, 0x1803, 1, struct.pack("<I", 0x481))) == req(0x60, 0x1803, 1)
    assert wire.sdo(req(0x23, 0x1803, 1, struct.pack("<I", 0x482))) == abort(0x1803, 1, 0x06090030)  # valid
    wire.nmt(0x01)
    assert wire.sdo(req(0x23, 0x1803, 1, struct.pack("<I", 0x80000481))) == abort(0x1803, 1, 0x08000022)
    frames = wire.sync(4)
    tpdo4 = [bytes(m.data) for m in frames if m.arbitration_id == 0x481]
    assert len(tpdo4) == 2 and all(len(d) == 4 for d in tpdo4)
    assert [m.arbitration_id for m in frames].count(0x181) == 4


def test_mapping_longer_than_64_bits_refused(wire: Wire) -> None:
    wire.sdo(req(0x23, 0x1A00, 0, b"\x00"))
    wire.sdo(req(0x23, 0x1800, 1, struct.pack("<I", 0x80000181)))
    assert wire.sdo(req(0x2F, 0x1A00, 0, b"\x00")) == req(0x60, 0x1A00, 0)
    for sub in range(1, 4):
        wire.sdo(req(0x23, 0x1A00, sub, struct.pack("<I", 0x60640020)))
    assert wire.sdo(req(0x2F, 0x1A00, 0, b"\x03")) == abort(0x1A00, 0, 0x06040042)


def test_wrong_length_pdo_is_counted_ignored_and_reported(wire: Wire) -> None:
    wire.nmt(0x01)
    out = wire.frame(0x301, b"\x06")  # RPDO2 (the controlword) is 2 bytes
    assert [(m.arbitration_id, bytes(m.data)) for m in out] == [(0x081, bytes([0x10, 0x82, 0, 2, 1, 0, 0, 0]))]
    out = wire.frame(0x301, b"\x06\x00\x10")
    assert [(m.arbitration_id, bytes(m.data)) for m in out] == [(0x081, bytes([0x20, 0x82, 0, 2, 3, 0, 0, 0]))]
    wire.sync()
    assert wire.statusword() & 0x6F == 0x40  # the controlword 0x0006 was not applied
    assert wire.node.counters.pdo_length_errors == 2
    assert int.from_bytes(wire.read(0x2120, 3)[4:8], "little") == 2
    wire.frame(0x301, b"\x06\x00")
    assert wire.statusword() & 0x6F == 0x21


def test_pdo_ignored_outside_operational(wire: Wire) -> None:
    wire.frame(0x301, b"\x06\x00")
    wire.sync()
    assert wire.statusword() & 0x6F == 0x40
    assert not [m for m in wire.sync() if m.arbitration_id == 0x181]  # no TPDO in pre-operational


def test_synchronous_rpdo_applies_on_sync(wire: Wire) -> None:
    wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.frame(0x301, struct.pack("<H", cw))  # RPDO2, event-driven: applied on receipt
    assert wire.statusword() & 0x6F == 0x27
    wire.frame(0x201, struct.pack("<h", 400))  # RPDO1, the D/A code: latched until SYNC
    assert wire.read(0x2100)[4:6] == b"\x00\x00"
    frames = wire.sync()
    assert wire.read(0x2100)[4:6] == struct.pack("<h", 400)
    tpdo1 = [bytes(m.data) for m in frames if m.arbitration_id == 0x181]
    assert tpdo1 == [struct.pack("<Hh", 0, 0)]  # encoder counter, speed monitor mV (the shaft at rest)


def test_sync_with_bad_length_counted(wire: Wire) -> None:
    wire.frame(0x080, b"\x01\x02")
    assert wire.node.counters.bad_frames == 1
    assert wire.node.counters.syncs == 0


def test_junk_sdo_counts_as_a_bad_frame(wire: Wire) -> None:
    wire.sdo(b"\x40\x00")
    assert int.from_bytes(wire.read(0x2120, 2)[4:8], "little") == 1


def test_nmt_stop_while_enabled_ends_in_a_command_timeout(wire: Wire) -> None:
    wire.write(0x200A, 0, (5).to_bytes(2, "little"))
    wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)
    wire.nmt(0x02)  # stopped: no RPDO reaches the drive, the SYNC still clocks it
    frames = wire.sync(8)
    emcy = [bytes(m.data) for m in frames if m.arbitration_id == 0x081]
    assert emcy == []  # no EMCY in STOPPED
    assert wire.node.state.name == "FAULT"
    assert wire.node.store.get_int(0x603F) == 0x8250
    assert not [m for m in frames if m.arbitration_id in (0x181, 0x281)]


def test_heartbeat_does_not_burst_after_a_stall(wire: Wire) -> None:
    wire.now = 5.0  # 50 periods late
    before = len(wire.sent)
    wire.node.poll(wire.now)
    wire.node.poll(wire.now)
    assert [m.arbitration_id for m in wire.sent[before:]] == [0x701]
    assert wire.node.next_deadline() == pytest.approx(5.1)


def enable(wire: Wire) -> None:
    wire.nmt(0x01)
    for cw in (0x06, 0x07, 0x0F):
        wire.controlword(cw)


def test_command_timeout_emcy_bytes(wire: Wire) -> None:
    wire.write(0x200A, 0, (10).to_bytes(2, "little"))
    enable(wire)
    frames = wire.sync(10)
    assert [m for m in frames if m.arbitration_id == 0x081] == []
    frames = wire.sync(1)
    emcy = [bytes(m.data) for m in frames if m.arbitration_id == 0x081]
    # 0x8250 RPDO timeout, register generic|communication, alarm 5, detail 1 = no command
    assert emcy == [bytes([0x50, 0x82, 0x11, 0x05, 0x01, 0x00, 0x00, 0x00])]
    assert wire.read(0x603F)[4:6] == b"\x50\x82"
    assert wire.read(0x1001)[4] == 0x11


def test_sync_loss_goes_to_fault_with_zero_torque(wire: Wire) -> None:
    wire.write(0x200A, 0, (10).to_bytes(2, "little"))
    enable(wire)
    wire.sync(3)
    wire.now += 0.011  # 11 periods without SYNC
    before = len(wire.sent)
    wire.node.poll(wire.now)
    emcy = [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x081]
    assert emcy == [bytes([0x50, 0x82, 0x11, 0x05, 0x02, 0x00, 0x00, 0x00])]  # detail 2 = no SYNC
    assert wire.statusword() & 0x4F == 0x08


def test_fault_reset_sends_the_no_error_emcy(wire: Wire) -> None:
    enable(wire)
    wire.write(0x2110, 1, bytes([4]))
    wire.controlword(0x00)
    out = wire.frame(0x601, req(0x2B, 0x6040, 0, b"\x80\x00"))
    emcy = [bytes(m.data) for m in out if m.arbitration_id == 0x081]
    assert emcy == [bytes(8)]
    assert wire.read(0x1001)[4] == 0


def test_event_driven_rpdo_applies_at_once(wire: Wire) -> None:
    assert wire.read(0x1401, 2)[4] == 0xFF  # RPDO2 (controlword): event-driven by default
    wire.nmt(0x01)
    wire.frame(0x301, b"\x06\x00")
    assert wire.statusword() & 0x6F == 0x21  # no SYNC needed


def test_acyclic_synchronous_tpdo_only_on_change(wire: Wire) -> None:
    wire.sdo(req(0x23, 0x1801, 1, struct.pack("<I", 0x80000281)))
    wire.sdo(req(0x2F, 0x1801, 2, b"\x00"))
    wire.sdo(req(0x23, 0x1801, 1, struct.pack("<I", 0x281)))
    wire.nmt(0x01)
    first = [m for m in wire.sync(3) if m.arbitration_id == 0x281]
    assert len(first) == 1  # sent once, then unchanged
    wire.controlword(0x06)
    assert len([m for m in wire.sync(3) if m.arbitration_id == 0x281]) == 1


def test_statusword_tpdo_on_change_with_inhibit_time_and_event_timer(wire: Wire) -> None:
    # TPDO2 (statusword, mode display): type 255, inhibit 10 ms, event timer 100 ms
    assert wire.read(0x1801, 2)[4] == 0xFF
    assert wire.read(0x1801, 3)[4:6] == (100).to_bytes(2, "little")
    assert wire.read(0x1801, 5)[4:6] == (100).to_bytes(2, "little")
    out = wire.nmt(0x01)  # entering OPERATIONAL sends the type-255 TPDOs at once
    assert [bytes(m.data) for m in out if m.arbitration_id == 0x281] == [struct.pack("<Hb", 0x0250, MODE0)]
    assert [m.arbitration_id for m in out if m.arbitration_id in (0x381, 0x481)] == []  # type 254: first SYNC
    wire.now = 0.002
    out = wire.frame(0x301, b"\x06\x00")  # READY TO SWITCH ON, within the inhibit time: not yet
    assert [m for m in out if m.arbitration_id == 0x281] == []
    assert wire.node.next_deadline() == pytest.approx(0.010)
    wire.now = 0.010
    before = len(wire.sent)
    wire.node.poll(wire.now)
    sent = [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x281]
    assert sent == [struct.pack("<Hb", 0x0231, MODE0)]
    wire.now = 0.030
    out = wire.frame(0x301, b"\x07\x00")  # after the inhibit time: at once
    assert [bytes(m.data) for m in out if m.arbitration_id == 0x281] == [struct.pack("<Hb", 0x0233, MODE0)]
    assert [m for m in wire.sync(5) if m.arbitration_id == 0x281] == []  # no change, no frame
    assert wire.node.next_deadline() == pytest.approx(0.100)  # the heartbeat; TPDO2's timer is at 0.130
    wire.now = 0.130
    before = len(wire.sent)
    wire.node.poll(wire.now)
    sent = [bytes(m.data) for m in wire.sent[before:] if m.arbitration_id == 0x281]
    assert sent == [struct.pack("<Hb", 0x0233, MODE0)]


def test_absolute_position_tpdo_at_its_event_timer_only(wire: Wire) -> None:
    # TPDO3 (position actual, velocity actual): type 254, 100 ms from the first SYNC in OPERATIONAL
    assert not [m for m in wire.nmt(0x01) if m.arbitration_id == 0x381]  # its data: computed at a SYNC
    frames = wire.sync(1)
    assert [bytes(m.data) for m in frames if m.arbitration_id == 0x381] == [struct.pack("<ii", 0, 0)]
    frames = wire.sync(99)
    assert [m for m in frames if m.arbitration_id == 0x381] == []  # SYNCs and changes do not send it
    frames = wire.sync(1)  # 100 ms after the first
    assert [bytes(m.data) for m in frames if m.arbitration_id == 0x381] == [struct.pack("<ii", 0, 0)]


def test_fd_pdo_set_selected_by_0x2130() -> None:
    wire = Wire(params={(0x2130, 0): 1})
    assert wire.read(0x1A00, 0)[4] == 7
    wire.nmt(0x82)  # reset communication installs the chosen set again
    assert wire.read(0x1A00, 0)[4] == 7 and wire.read(0x1801, 1)[7] & 0x80  # TPDO2 not valid
    wire.nmt(0x01)
    frames = wire.sync()
    tpdo1 = [m for m in frames if m.arbitration_id == 0x181]
    assert len(tpdo1) == 1 and tpdo1[0].is_fd and len(tpdo1[0].data) == 16
    assert struct.unpack_from("<HbB", bytes(tpdo1[0].data))[0] & 0x6F == 0x40  # statusword first
    assert not [m for m in frames if m.arbitration_id in (0x281, 0x381, 0x481)]
