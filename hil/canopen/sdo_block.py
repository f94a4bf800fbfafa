"""SDO block transfer of the server (CiA 301 §7.2.4.3.9-§7.2.4.3.16): one open block download or
upload, as :class:`~hil.canopen.sdo.SdoServer` drives it.

Each transfer takes the client's frames one at a time and returns the frames to send: none while a
download sub-block comes in, one answer at the end of a sub-block, a whole sub-block (up to 127
segments) for an upload. The server supports CRC; its initiate answer says so (sc) only when the
client's said it does too (cc), since CRC is used only when both do, and a client may take sc alone as
the answer (canopen 2.4's BlockUploadStream does). Everything a client gets wrong raises
:class:`SdoAbort` with the code CiA 301 gives it: 0x05040001 a frame the transfer does not expect
here, 0x05040002 a block size outside 1..127, 0x05040003 a sequence number outside 1..blksize
(download segment; upload acknowledgement), 0x05040004 a CRC that is not the data's, 0x06070012/13
more or fewer bytes than announced; the server's timeout (0x05040000) is SdoServer's.

A download segment out of order (one lost or garbled) ends its sub-block at once: the answer
acknowledges the last segment received in order, and the client repeats the rest (§7.2.4.3.12,
as CANopenNode does); segments still in flight from the broken sub-block are ignored until the
repeated one starts again at sequence number 1.
"""

from __future__ import annotations

import struct
from enum import Enum
from typing import Protocol

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.protocol import (
    SDO_BLOCK_COMMAND_NARROW,
    SDO_BLOCK_COMMAND_WIDE,
    SDO_BLOCK_CRC,
    SDO_BLOCK_LAST,
    SDO_BLOCK_MAX,
    SDO_BLOCK_SEQNO,
    SDO_BLOCK_SIZE,
    SDO_BLOCK_UNUSED_SHIFT,
    SDO_CS_SHIFT,
    SDO_SCS_BLOCK_DOWNLOAD,
    SDO_SCS_BLOCK_UPLOAD,
    SDO_SEGMENT_DATA,
    BlockCommand,
    ClientCommand,
    sdo_block,
    sdo_crc,
)

HEADER = struct.Struct("<BHB")  # command byte, index, subindex
SIZE = struct.Struct("<I")
END_CRC = struct.Struct("<BH")  # an end frame: command byte, CRC
ACK = struct.Struct("<BBB")  # a block answer: command byte, ackseq, blksize
MAX_DOWNLOAD = 0xFFFF  # bytes a download may bring (as a segmented one)
_UNUSED_MASK = 0x07


class Writer(Protocol):
    """What a download needs of the node (the part of ObjectAccess that stores)."""

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None: ...


def _frame(command: int, rest: bytes = b"") -> bytes:
    return (bytes([command]) + rest).ljust(8, b"\x00")


def block_size(value: int) -> int:
    """``value`` as a block size; 0x05040002 outside 1..127."""
    if not 1 <= value <= SDO_BLOCK_MAX:
        raise SdoAbort(AbortCode.BLOCK_SIZE, f"block size {value}, not 1..{SDO_BLOCK_MAX}")
    return value


def _mask(specifier: int) -> int:
    return SDO_BLOCK_COMMAND_NARROW if specifier == ClientCommand.BLOCK_DOWNLOAD else SDO_BLOCK_COMMAND_WIDE


def is_initiate(command: int) -> bool:
    """Whether a client's block frame is an initiate (download: cs bit 0 = 0; upload: cs bits 1..0 = 0)."""
    return command & _mask(command >> SDO_CS_SHIFT) == BlockCommand.INITIATE


def expect(command: int, specifier: int, which: BlockCommand, what: str) -> None:
    """0x05040001 unless ``command`` is the client's block frame ``which`` of ``specifier``."""
    if command >> SDO_CS_SHIFT != specifier or command & _mask(specifier) != which:
        raise SdoAbort(AbortCode.COMMAND_SPECIFIER, f"0x{command:02X} where {what} was due")


class Phase(Enum):
    SUB_BLOCK = "sub-block"  # download: segments come; upload: segments go out, the client's answer is due
    START = "start"  # upload: the client's start is due
    END = "end"  # download: the client's end is due; upload: the client's end answer is due


class BlockDownload:
    """A block download the server accepted (its initiate answered by :meth:`initiate_answer`)."""

    crc_of = staticmethod(sdo_crc)

    def __init__(self, index: int, subindex: int, crc: bool, size: int | None, blksize: int) -> None:
        self.index, self.subindex = index, subindex
        self.crc = crc  # the client supports it (this server always does): both use it
        self.size = size
        self.blksize = blksize
        self.phase = Phase.SUB_BLOCK
        self.done = False  # the end answered: the transfer is over
        self._seqno = 0  # the last segment of this sub-block received in order
        self._broken = False  # a segment came out of order: ignore until seqno 1 starts the repeat
        self._data = bytearray()
        self._block_start = 0  # len(_data) when this sub-block began

    def initiate_answer(self) -> bytes:
        command = sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.INITIATE, SDO_BLOCK_CRC if self.crc else 0)
        return HEADER.pack(command, self.index, self.subindex) + bytes([self.blksize, 0, 0, 0])

    def on_frame(self, command: int, data: bytes, access: Writer) -> bytes | None:
        """The answer to one client frame (None: none due yet); raises SdoAbort."""
        if self.phase is Phase.END:
            return self._end(command, data, access)
        return self._segment(command, data)

    def _segment(self, command: int, data: bytes) -> bytes | None:
        seqno = command & SDO_BLOCK_SEQNO
        if not 1 <= seqno <= self.blksize:
            raise SdoAbort(AbortCode.SEQUENCE_NUMBER, f"segment {seqno} in a block of {self.blksize}")
        if self._broken:
            if seqno != 1:
                return None  # still the broken sub-block's segments
            self._broken = False
        if seqno != self._seqno + 1:
            if seqno <= self._seqno:
                return None  # a repeat of one already taken
            self._broken = True  # one lost or garbled: the client repeats from the last in order
            return self._answer()
        self._seqno = seqno
        self._data += data[1 : 1 + SDO_SEGMENT_DATA]
        if len(self._data) > MAX_DOWNLOAD:
            raise SdoAbort(AbortCode.OUT_OF_MEMORY, "block download too long")
        if command & SDO_BLOCK_LAST:
            self.phase = Phase.END
            return self._answer()
        if seqno == self.blksize:
            return self._answer()
        return None

    def _answer(self) -> bytes:
        ackseq = self._seqno
        del self._data[self._block_start + ackseq * SDO_SEGMENT_DATA :]  # nothing after the last in order
        self._block_start = len(self._data)
        self._seqno = 0
        return _frame(sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.ACK), bytes([ackseq, self.blksize]))

    def _end(self, command: int, data: bytes, access: Writer) -> bytes:
        expect(command, ClientCommand.BLOCK_DOWNLOAD, BlockCommand.END, "the end of the block download")
        unused = (command >> SDO_BLOCK_UNUSED_SHIFT) & _UNUSED_MASK
        payload = bytes(self._data[: len(self._data) - unused])
        if self.size is not None and len(payload) != self.size:
            code = AbortCode.LENGTH_TOO_HIGH if len(payload) > self.size else AbortCode.LENGTH_TOO_LOW
            raise SdoAbort(code, f"{len(payload)} bytes received, {self.size} announced")
        if self.crc:
            _, crc = END_CRC.unpack_from(data)
            if crc != self.crc_of(payload):
                raise SdoAbort(AbortCode.CRC, f"CRC 0x{crc:04X}, the data's is 0x{self.crc_of(payload):04X}")
        access.sdo_write(self.index, self.subindex, payload)
        self.done = True
        return _frame(sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.END))


class BlockUpload:
    """A block upload the server accepted (its initiate answered by :meth:`initiate_answer`)."""

    crc_of = staticmethod(sdo_crc)

    def __init__(self, index: int, subindex: int, payload: bytes, crc: bool, blksize: int) -> None:
        self.index, self.subindex = index, subindex
        self.payload = payload
        self.crc = crc
        self.blksize = blksize
        self.phase = Phase.START
        self._offset = 0  # bytes the client acknowledged
        self._sent = 0  # segments of the sub-block on its way

    def initiate_answer(self) -> bytes:
        flags = (SDO_BLOCK_CRC if self.crc else 0) | SDO_BLOCK_SIZE
        command = sdo_block(SDO_SCS_BLOCK_UPLOAD, BlockCommand.INITIATE, flags)
        return HEADER.pack(command, self.index, self.subindex) + SIZE.pack(len(self.payload))

    def on_frame(self, command: int, data: bytes) -> list[bytes]:
        """The frames to send for one client frame (none: the transfer is over); raises SdoAbort."""
        if self.phase is Phase.START:
            expect(command, ClientCommand.BLOCK_UPLOAD, BlockCommand.START, "the start of the block upload")
            return self._sub_block()
        if self.phase is Phase.END:
            expect(command, ClientCommand.BLOCK_UPLOAD, BlockCommand.END, "the end answer of the block upload")
            return []
        expect(command, ClientCommand.BLOCK_UPLOAD, BlockCommand.ACK, "the answer to a sub-block")
        _, ackseq, blksize = ACK.unpack_from(data)
        if ackseq > self._sent:
            raise SdoAbort(AbortCode.SEQUENCE_NUMBER, f"segment {ackseq} acknowledged, {self._sent} sent")
        self.blksize = block_size(blksize)
        self._offset = min(len(self.payload), self._offset + ackseq * SDO_SEGMENT_DATA)
        if ackseq == self._sent and self._last_sent:
            self.phase = Phase.END
            return [self.end_frame()]
        return self._sub_block()  # the next one, or the rest of this one again

    def end_frame(self) -> bytes:
        """The server's end: the unused bytes of the last segment, the CRC (0 without)."""
        unused = -len(self.payload) % SDO_SEGMENT_DATA if self.payload else SDO_SEGMENT_DATA
        crc = self.crc_of(self.payload) if self.crc else 0
        return _frame(sdo_block(SDO_SCS_BLOCK_UPLOAD, BlockCommand.END, unused=unused), crc.to_bytes(2, "little"))

    @property
    def _last_sent(self) -> bool:
        return self._offset >= len(self.payload)

    def _sub_block(self) -> list[bytes]:
        self.phase = Phase.SUB_BLOCK
        frames = []
        offset = self._offset
        for seqno in range(1, self.blksize + 1):
            chunk = self.payload[offset : offset + SDO_SEGMENT_DATA]
            offset += SDO_SEGMENT_DATA
            last = offset >= len(self.payload)
            frames.append(_frame(seqno | (SDO_BLOCK_LAST if last else 0), chunk))
            if last:
                break
        self._sent = len(frames)
        return frames
