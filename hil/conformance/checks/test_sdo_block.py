"""SDO block transfer (CiA 301 §7.2.4.3.9-§7.2.4.3.16, CCT group SDO): block upload of a string or
domain, block download, with and without CRC, sub-blocks smaller than the object, and the errors:
a segment out of order, a wrong CRC, a block size outside 1..127, more or fewer bytes than announced,
a client's abort, the server's timeout.

Block transfer is optional: a case skips when the node aborts the block initiate with 0x05040001
(what CiA 301 gives a server without it). The objects come from the EDS: the longest readable string
or domain (its default, where the EDS has one) to upload; a writable string or domain to download,
else the heartbeat time 0x1017 (a one-segment transfer), restored afterwards."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import canopen
import pytest
from canopen.objectdictionary import ODVariable
from canopen.objectdictionary import datatypes as dt

from hil.canopen.errors import AbortCode
from hil.canopen.protocol import (
    SDO_BLOCK_CRC,
    SDO_BLOCK_SEQNO,
    SDO_SCS_BLOCK_DOWNLOAD,
    BlockCommand,
    ClientCommand,
    sdo_block,
    sdo_crc,
    sdo_initiate,
)
from hil.conformance.block import BlockClient, segment, segments_of
from hil.conformance.clauses import Clause, clause
from hil.conformance.declaration import readable, variable, variables, writable
from hil.conformance.probe import HEARTBEAT_TIME, DriveProbe
from hil.conformance.tester import SDO_FRAME, SDO_TX_BASE, CheckTimeout, SdoAborted, abort_of, limit

pytestmark = pytest.mark.hil_profile("drive")

LONG_TYPES = (dt.VISIBLE_STRING, dt.OCTET_STRING, dt.UNICODE_STRING, dt.DOMAIN)
NOT_OFFERED = "block transfer not offered: its initiate aborted with 0x05040001"
DEVICE_TYPE = 0x1000
DOWNLOAD_BYTES = 40  # a string or domain download: 6 segments


@dataclass
class Target:
    var: ODVariable
    data: bytes  # what the download writes
    original: bytes

    @property
    def name(self) -> str:
        return f"0x{self.var.index:04X}:{self.var.subindex:02X} {self.var.name}"


def _long(var: ODVariable) -> bool:
    return var.data_type in LONG_TYPES


def upload_object(eds: canopen.ObjectDictionary) -> ODVariable:
    """The readable string or domain with the longest EDS default (0x1008, the device name, on most)."""
    found = [var for index in sorted(eds) for var in variables(eds, index) if _long(var) and readable(var)]
    if not found:
        pytest.skip("the EDS declares no readable string or domain to block-upload")
    return max(found, key=lambda v: len(v.default or b"") if isinstance(v.default, (bytes, str)) else 0)


@pytest.fixture
def target(drive: DriveProbe, node_eds: canopen.ObjectDictionary) -> Iterator[Target]:
    """The object a download writes: a writable string or domain, else 0x1017; restored afterwards."""
    tester = drive.tester
    long = [v for i in sorted(node_eds) for v in variables(node_eds, i) if _long(v) and writable(v) and readable(v)]
    if long:
        var = long[0]
        original = tester.upload(drive.node, var.index, var.subindex)
        data = b"".join(b"hil block download %02d " % n for n in range(2))[:DOWNLOAD_BYTES]
    else:
        heartbeat = variable(node_eds, HEARTBEAT_TIME)
        if heartbeat is None or not writable(heartbeat):
            pytest.skip("the EDS declares no writable string or domain, nor a writable 0x1017, to block-download")
        var = heartbeat
        original = tester.upload(drive.node, HEARTBEAT_TIME)
        data = ((int.from_bytes(original, "little") + 1) & 0xFFFF).to_bytes(len(original), "little")
    yield Target(var, data, original)
    try:
        if tester.upload(drive.node, var.index, var.subindex) != original:
            if len(original) <= 4 and original:
                tester.download(drive.node, var.index, var.subindex, original)
            else:
                tester.download_segmented(drive.node, var.index, var.subindex, original)
    except (SdoAborted, CheckTimeout):
        pass  # the case's own failure says what went wrong


def offered(call: object) -> None:
    """Skip the case when ``call`` was a block initiate aborted with 0x05040001."""
    if isinstance(call, SdoAborted) and call.code == AbortCode.COMMAND_SPECIFIER:
        pytest.skip(NOT_OFFERED)


def read_back(drive: DriveProbe, target: Target) -> bytes:
    return drive.tester.upload(drive.node, target.var.index, target.var.subindex)


UPLOADS = [("crc", True, 127), ("no-crc", False, 127), ("sub-blocks-of-2", True, 2)]


@pytest.mark.parametrize(("crc", "blksize"), [u[1:] for u in UPLOADS], ids=[u[0] for u in UPLOADS])
@clause(Clause.SDO_BLOCK)
def test_block_upload(drive: DriveProbe, node_eds: canopen.ObjectDictionary, crc: bool, blksize: int) -> None:
    """block upload of the EDS's longest readable string or domain: sequence numbers 1..blksize per sub-block,
    the end's unused bytes and CRC (CRC-16-CCITT, init 0) agree with the data, which equals a segmented
    upload's"""
    var = upload_object(node_eds)
    client = BlockClient(drive.tester, drive.node)
    try:
        upload = client.upload(var.index, var.subindex, crc, blksize)
    except SdoAborted as exc:
        offered(exc)
        raise
    segmented = drive.tester.upload(drive.node, var.index, var.subindex)
    assert upload.data == segmented, f"block upload {upload.data!r}, segmented upload {segmented!r}"
    due = -(-len(segments_of(segmented)) // blksize)
    assert upload.sub_blocks == due, f"{upload.sub_blocks} sub-blocks of {blksize} segments, {due} due"


@pytest.mark.parametrize("crc", [True, False], ids=["crc", "no-crc"])
@clause(Clause.SDO_BLOCK)
def test_block_download(drive: DriveProbe, target: Target, crc: bool) -> None:
    """block download (size indicated) into a writable string or domain (else 0x1017): every sub-block
    acknowledged in full, the end answered A1, the object then uploads as written"""
    client = BlockClient(drive.tester, drive.node)
    try:
        client.download(target.var.index, target.var.subindex, target.data, crc)
    except SdoAborted as exc:
        offered(exc)
        raise
    got = read_back(drive, target)
    assert got == target.data, f"{target.name} uploads {got.hex(' ')} after a block download of {target.data.hex(' ')}"


@clause(Clause.SDO_BLOCK_CRC)
def test_block_download_wrong_crc(drive: DriveProbe, target: Target) -> None:
    """a block download whose end carries a wrong CRC: abort 0x05040004, the object unchanged"""
    client = BlockClient(drive.tester, drive.node)
    try:
        answer = client.initiate_download(target.var.index, target.var.subindex, len(target.data), True)
    except SdoAborted as exc:
        offered(exc)
        raise
    if not answer[0] & SDO_BLOCK_CRC:
        client.abort(AbortCode.GENERAL)
        pytest.skip("the server does not support CRC (sc = 0 in its initiate answer)")
    pieces = segments_of(target.data)
    client.sub_block([segment(n, p, n == len(pieces)) for n, p in enumerate(pieces, 1)], "the sub-block answer")
    wrong = sdo_crc(target.data) ^ 0x5A5A
    with pytest.raises(SdoAborted) as aborted:
        client.end_download(7 - len(pieces[-1]), wrong)
    assert aborted.value.code == AbortCode.CRC, f"wrong CRC: abort 0x{aborted.value.code:08X}, expected 0x05040004"
    assert read_back(drive, target) == target.original, f"{target.name} written by a download with a wrong CRC"


@clause(Clause.SDO_BLOCK_SEQUENCE)
def test_block_download_segment_out_of_order(drive: DriveProbe, target: Target) -> None:
    """a block download whose first segment comes as sequence number 2: the server acknowledges 0 (the last
    in order) or aborts 0x05040003; acknowledged, the segment repeated as 1 completes the download"""
    client = BlockClient(drive.tester, drive.node)
    try:
        client.initiate_download(target.var.index, target.var.subindex, len(target.data), False)
    except SdoAborted as exc:
        offered(exc)
        raise
    pieces = segments_of(target.data)
    first = segment(2, pieces[0], len(pieces) == 1)
    try:
        ack = client.sub_block([first], "the answer to a segment out of order")
    except SdoAborted as exc:
        assert exc.code == AbortCode.SEQUENCE_NUMBER, f"abort 0x{exc.code:08X}, expected 0x05040003 or an answer"
        return
    assert ack[0] == sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.ACK) and ack[1] == 0, (
        f"segment 2 first: answered {ack.hex(' ')}, expected A2 00 (nothing in order) or abort 0x05040003")
    blksize = ack[2]
    sent = 0
    while sent < len(pieces):
        block = pieces[sent:sent + blksize]
        last = sent + len(block) == len(pieces)
        ack = client.sub_block([segment(n, p, last and n == len(block)) for n, p in enumerate(block, 1)],
                               "the answer to the repeated sub-block")
        assert ack[1] == len(block), f"repeated sub-block of {len(block)}: answered {ack.hex(' ')}"
        sent += len(block)
        blksize = ack[2]
    client.end_download(7 - len(pieces[-1]), 0)
    assert read_back(drive, target) == target.data, f"{target.name} not written after the repeat"


@pytest.mark.parametrize("blksize", [0, 128])
@clause(Clause.SDO_BLOCK_SIZE)
def test_block_upload_invalid_block_size(drive: DriveProbe, node_eds: canopen.ObjectDictionary,
                                         blksize: int) -> None:
    """a block upload initiate asking for 0 or 128 segments a sub-block: abort 0x05040002"""
    var = upload_object(node_eds)
    client = BlockClient(drive.tester, drive.node)
    try:
        answer = client.initiate_upload(var.index, var.subindex, True, blksize, check=False)
    except SdoAborted as exc:
        offered(exc)
        assert exc.code == AbortCode.BLOCK_SIZE, f"block size {blksize}: abort 0x{exc.code:08X}, expected 0x05040002"
        return
    client.abort(AbortCode.GENERAL)
    raise AssertionError(f"block size {blksize}: the initiate answered {answer.hex(' ')}, expected abort 0x05040002")


@pytest.mark.parametrize(("extra", "codes"), [(1, {AbortCode.LENGTH_TOO_HIGH, AbortCode.LENGTH_MISMATCH}),
                                              (-1, {AbortCode.LENGTH_TOO_LOW, AbortCode.LENGTH_MISMATCH})],
                         ids=["more", "fewer"])
@clause(Clause.SDO_SIZE)
def test_block_download_size_indication(drive: DriveProbe, target: Target, extra: int, codes: set[int]) -> None:
    """a block download delivering one byte more / fewer than it announced: aborted 0x06070012 / 0x06070013
    (or 0x06070010), the object unchanged"""
    client = BlockClient(drive.tester, drive.node)
    data = target.data + b"\x01" if extra > 0 else target.data[:-1]
    try:
        client.initiate_download(target.var.index, target.var.subindex, len(target.data), False)
    except SdoAborted as exc:
        offered(exc)
        raise
    pieces = segments_of(data)
    try:
        client.sub_block([segment(n, p, n == len(pieces)) for n, p in enumerate(pieces, 1)], "the sub-block answer")
        client.end_download(7 - len(pieces[-1]), 0)
    except SdoAborted as exc:
        assert exc.code in codes, f"{len(data)} bytes for {len(target.data)} announced: abort 0x{exc.code:08X}"
    else:
        raise AssertionError(f"{len(data)} bytes for {len(target.data)} announced: taken (A1), expected an abort")
    assert read_back(drive, target) == target.original, f"{target.name} written by a download of the wrong size"


@clause(Clause.SDO_PROTOCOL)
def test_client_abort_during_a_sub_block(drive: DriveProbe, target: Target) -> None:
    """a client abort (0x80) in the middle of a download sub-block: no answer, the transfer is gone (an
    upload of 0x1000 is served), the object unchanged"""
    client = BlockClient(drive.tester, drive.node)
    try:
        client.initiate_download(target.var.index, target.var.subindex, None, False)  # no size: 0x1017 too
    except SdoAborted as exc:
        offered(exc)
        raise
    tester = drive.tester
    start = tester.mark()
    client.send(segment(1, bytes(7), False))
    client.abort(AbortCode.GENERAL)
    answers = tester.quiet(limit(0.3), tester.is_id(SDO_TX_BASE + drive.node), since=start)
    assert not answers, f"answered a client abort in a sub-block: {[bytes(m.data).hex(' ') for m in answers]}"
    reply = tester.sdo(drive.node, SDO_FRAME.pack(sdo_initiate(ClientCommand.INITIATE_UPLOAD), DEVICE_TYPE, 0, b""))
    assert abort_of(reply) is None, f"an upload of 0x1000 after the abort: {reply.hex(' ')}"
    assert read_back(drive, target) == target.original


@pytest.mark.parametrize("side", ["download", "upload"])
@clause(Clause.SDO_BLOCK_TIMEOUT)
def test_block_transfer_times_out(drive: DriveProbe, node_eds: canopen.ObjectDictionary, target: Target,
                                  side: str) -> None:
    """a block download left after its initiate / an upload left after its first sub-block: the server
    aborts it with 0x05040000 (its timeout is its own)"""
    client = BlockClient(drive.tester, drive.node)
    tester = drive.tester
    try:
        if side == "download":
            client.initiate_download(target.var.index, target.var.subindex, len(target.data), False)
            start = tester.mark()
        else:
            var = upload_object(node_eds)
            client.initiate_upload(var.index, var.subindex, False, 1)
            start = tester.mark()
            client.send(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.START)]))
    except SdoAborted as exc:
        offered(exc)
        raise
    try:  # upload: the sub-block of 1 segment, then the abort; download: the abort
        frames = client.answers(start, 2 if side == "upload" else 1, "the timeout abort", timeout=limit(3.0))
    except CheckTimeout:
        pytest.skip("no abort within 3 s: the server keeps an open block transfer (a timeout is not required)")
    abort = abort_of(frames[-1])
    assert abort is not None and abort.code == AbortCode.TIMEOUT, (
        f"an open block {side}: {[f.hex(' ') for f in frames]}, expected abort 0x05040000")
    if side == "upload":
        assert [f[0] & SDO_BLOCK_SEQNO for f in frames[:-1]] == [1], "a sub-block of 1: one segment, then the abort"
