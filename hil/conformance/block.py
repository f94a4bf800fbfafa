"""The suite's SDO block client (CiA 301 §7.2.4.3.9-§7.2.4.3.16) in raw frames, so a case can send
exactly the frame it means, a wrong one included, and see every frame the node answers.

:meth:`BlockClient.upload` and :meth:`BlockClient.download` run whole transfers and check each answer
as they go (an AssertionError names the frame); an abort anywhere raises :class:`SdoAborted`. The
steps they are made of are public for the cases that break a transfer on purpose.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from hil.canopen.protocol import SDO_BLOCK_COMMAND_NARROW as NARROW
from hil.canopen.protocol import SDO_BLOCK_COMMAND_WIDE as WIDE
from hil.canopen.protocol import (
    SDO_BLOCK_CRC,
    SDO_BLOCK_LAST,
    SDO_BLOCK_MAX,
    SDO_BLOCK_SEQNO,
    SDO_BLOCK_SIZE,
    SDO_BLOCK_UNUSED_SHIFT,
    SDO_SCS_BLOCK_DOWNLOAD,
    SDO_SCS_BLOCK_UPLOAD,
    SDO_SEGMENT_DATA,
    BlockCommand,
    ClientCommand,
    sdo_block,
    sdo_crc,
    sdo_specifier,
)
from hil.conformance.tester import SDO_FRAME, SDO_RX_BASE, SDO_TX_BASE, SdoAborted, Tester, abort_of, limit

_UNUSED = 0x07


@dataclass
class Upload:
    data: bytes
    size: int | None  # as the initiate answer indicated it
    crc: bool  # both sides used CRC
    sub_blocks: int


def segments_of(data: bytes) -> list[bytes]:
    """The 7-byte pieces of ``data`` (one empty piece for no data)."""
    return [data[i:i + SDO_SEGMENT_DATA] for i in range(0, max(len(data), 1), SDO_SEGMENT_DATA)]


def segment(seqno: int, chunk: bytes, last: bool) -> bytes:
    return bytes([seqno | (SDO_BLOCK_LAST if last else 0)]) + chunk.ljust(SDO_SEGMENT_DATA, b"\0")


class BlockClient:
    """Block transfers with node ``node`` over ``tester``'s bus connection."""

    def __init__(self, tester: Tester, node: int) -> None:
        self.tester, self.node = tester, node
        self._index = self._subindex = 0

    # --- frames ----------------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        self.tester.send(SDO_RX_BASE + self.node, data.ljust(8, b"\0"))

    def answers(self, since: int, count: int, what: str, timeout: float | None = None) -> list[bytes]:
        """The node's next ``count`` SDO frames after log position ``since`` (an abort ends them early)."""
        got: list[bytes] = []
        position = since
        for _ in range(count):
            position, msg = self.tester.wait_for(self.tester.is_id(SDO_TX_BASE + self.node),
                                                 limit(1.0) if timeout is None else timeout, position, what)
            position += 1
            got.append(bytes(msg.data))
            if abort_of(got[-1]) is not None:
                break
        return got

    def request(self, data: bytes, what: str, count: int = 1) -> list[bytes]:
        start = self.tester.mark()
        self.send(data)
        got = self.answers(start, count, what)
        self._raise_abort(got[-1])
        return got

    def abort(self, code: int) -> None:
        self.tester.abort_transfer(self.node, self._index, self._subindex, code)

    def _raise_abort(self, frame: bytes) -> None:
        abort = abort_of(frame)
        if abort is not None:
            raise SdoAborted(abort.index, abort.subindex, abort.code)

    # --- upload ----------------------------------------------------------------------------------
    def initiate_upload(self, index: int, subindex: int, crc: bool, blksize: int = SDO_BLOCK_MAX,
                        threshold: int = 0, check: bool = True) -> bytes:
        """The answer to a block upload initiate (SdoAborted on an abort), checked to be the block
        initiate's answer unless not ``check``."""
        self._index, self._subindex = index, subindex
        command = sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.INITIATE, SDO_BLOCK_CRC if crc else 0)
        answer = self.request(SDO_FRAME.pack(command, index, subindex, bytes([blksize, threshold])),
                              f"answer to the block upload initiate of 0x{index:04X}:{subindex:02X}")[0]
        if check:
            assert sdo_specifier(answer[0]) == SDO_SCS_BLOCK_UPLOAD and answer[0] & NARROW == BlockCommand.INITIATE, (
                f"block upload initiate (protocol switch threshold {threshold}) answered {answer.hex(' ')}, "
                "expected scs 6 ss 0 (0xC0..0xC6)")
            assert struct.unpack_from("<HB", answer, 1) == (index, subindex), (
                f"answer names another object: {answer.hex()}")
        return answer

    def upload(self, index: int, subindex: int, crc: bool, blksize: int = SDO_BLOCK_MAX) -> Upload:
        """A whole block upload, every answer checked."""
        answer = self.initiate_upload(index, subindex, crc, blksize)
        size = struct.unpack_from("<I", answer, 4)[0] if answer[0] & SDO_BLOCK_SIZE else None
        both_crc = crc and bool(answer[0] & SDO_BLOCK_CRC)
        data = bytearray()
        request = bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.START)])
        sub_blocks = 0
        while True:
            sub_blocks += 1
            start = self.tester.mark()
            self.send(request)
            frames = self._sub_block(start, blksize)
            for frame in frames:
                data += frame[1:]
            request = bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.ACK), len(frames), blksize])
            if frames[-1][0] & SDO_BLOCK_LAST:
                break
            assert len(data) <= (size if size is not None else 1 << 16) + SDO_SEGMENT_DATA, "upload without end"
        end = self.request(request, "the end of the block upload")[0]
        assert sdo_specifier(end[0]) == SDO_SCS_BLOCK_UPLOAD and end[0] & NARROW == BlockCommand.END, (
            f"after the last sub-block: {end.hex(' ')}, expected the end (scs 6 ss 1)")
        unused = (end[0] >> SDO_BLOCK_UNUSED_SHIFT) & _UNUSED
        payload = bytes(data[:len(data) - unused])
        if size is not None:
            assert len(payload) == size, f"{len(payload)} bytes uploaded (end: {unused} unused), {size} indicated"
        if both_crc:
            crc_value = struct.unpack_from("<H", end, 1)[0]
            assert crc_value == sdo_crc(payload), (
                f"end CRC 0x{crc_value:04X}, the data's is 0x{sdo_crc(payload):04X} (CRC-16-CCITT, init 0)")
        self.send(bytes([sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.END)]))
        return Upload(payload, size, both_crc, sub_blocks)

    def _sub_block(self, since: int, blksize: int) -> list[bytes]:
        frames: list[bytes] = []
        position = since
        while len(frames) < blksize:
            position, msg = self.tester.wait_for(self.tester.is_id(SDO_TX_BASE + self.node), limit(1.0), position,
                                                 f"segment {len(frames) + 1} of a sub-block")
            position += 1
            frame = bytes(msg.data)
            self._raise_abort(frame)
            assert frame[0] & SDO_BLOCK_SEQNO == len(frames) + 1, (
                f"sub-block segment {frame.hex(' ')}: sequence number {frame[0] & SDO_BLOCK_SEQNO}, "
                f"expected {len(frames) + 1}")
            frames.append(frame)
            if frame[0] & SDO_BLOCK_LAST:
                break
        return frames

    # --- download --------------------------------------------------------------------------------
    def initiate_download(self, index: int, subindex: int, size: int | None, crc: bool) -> bytes:
        """The answer to a block download initiate (SdoAborted on an abort)."""
        self._index, self._subindex = index, subindex
        flags = (SDO_BLOCK_CRC if crc else 0) | (SDO_BLOCK_SIZE if size is not None else 0)
        command = sdo_block(ClientCommand.BLOCK_DOWNLOAD, BlockCommand.INITIATE, flags)
        answer = self.request(SDO_FRAME.pack(command, index, subindex, struct.pack("<I", size or 0)),
                              f"answer to the block download initiate of 0x{index:04X}:{subindex:02X}")[0]
        assert sdo_specifier(answer[0]) == SDO_SCS_BLOCK_DOWNLOAD and answer[0] & WIDE == BlockCommand.INITIATE, (
            f"block download initiate answered {answer.hex(' ')}, expected scs 5 ss 0 (0xA0 / 0xA4)")
        assert struct.unpack_from("<HB", answer, 1) == (index, subindex), f"answer names another object: {answer.hex()}"
        assert 1 <= answer[4] <= SDO_BLOCK_MAX, f"the server's block size {answer[4]}, not 1..{SDO_BLOCK_MAX}"
        return answer

    def sub_block(self, frames: list[bytes], what: str) -> bytes:
        """Send segment frames; the server's answer after them (SdoAborted on an abort)."""
        start = self.tester.mark()
        for frame in frames:
            self.send(frame)
        answer = self.answers(start, 1, what)[0]
        self._raise_abort(answer)
        return answer

    def end_download(self, unused: int, crc: int) -> bytes:
        command = sdo_block(ClientCommand.BLOCK_DOWNLOAD, BlockCommand.END, unused=unused)
        return self.request(bytes([command]) + crc.to_bytes(2, "little"), "answer to the block download end")[0]

    def download(self, index: int, subindex: int, data: bytes, crc: bool, announce: int | None = -1,
                 crc_error: int = 0) -> bytes:
        """A whole block download of ``data`` (size ``announce``: -1 its length, None not indicated); the
        end's CRC xor ``crc_error``. The server's end answer; SdoAborted on an abort."""
        answer = self.initiate_download(index, subindex, len(data) if announce == -1 else announce, crc)
        both_crc = crc and bool(answer[0] & SDO_BLOCK_CRC)
        blksize = answer[4]
        pieces = segments_of(data)
        sent = 0
        while sent < len(pieces):
            block = pieces[sent:sent + blksize]
            last = sent + len(block) == len(pieces)
            frames = [segment(n, chunk, last and n == len(block)) for n, chunk in enumerate(block, 1)]
            ack = self.sub_block(frames, f"the answer to sub-block of segments {sent + 1}..{sent + len(block)}")
            assert ack[0] == sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.ACK) and ack[1] == len(block), (
                f"after {len(block)} segments: {ack.hex(' ')}, expected A2 {len(block):02X} (all acknowledged)")
            assert 1 <= ack[2] <= SDO_BLOCK_MAX, f"the server's next block size {ack[2]}, not 1..{SDO_BLOCK_MAX}"
            sent += len(block)
            blksize = ack[2]
        unused = SDO_SEGMENT_DATA - len(pieces[-1])
        end = self.end_download(unused, (sdo_crc(data) if both_crc else 0) ^ crc_error)
        assert end[0] == sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.END), (
            f"block download end answered {end.hex(' ')}, expected A1")
        return end
