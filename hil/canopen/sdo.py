"""SDO server (CiA 301 §7.2.4): expedited, segmented and block upload and download.

:meth:`SdoServer.handle` takes one request (the 8 data bytes of the client's 0x600+id frame) and
returns the 8-byte response, or None when the protocol wants no answer (an abort from the client).
Every refused request is answered with an abort frame and a code from
:class:`~hil.canopen.errors.AbortCode`; nothing a client sends raises out of ``handle``. Object
access goes through the :class:`ObjectAccess` seam (the node checks access rights, limits and its
own rules there). Block transfers are :mod:`hil.canopen.sdo_block`'s; an upload's sub-block goes out
one segment per :meth:`SdoServer.poll` (the node sends one answer per request, and polls again at
once while :attr:`SdoServer.deadline` is due).
"""

from __future__ import annotations

import logging
import struct
from collections import deque
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.protocol import (
    SDO_BLOCK_CRC,
    SDO_BLOCK_SIZE,
    SDO_EXPEDITED,
    SDO_EXPEDITED_MAX,
    SDO_LAST_SEGMENT,
    SDO_SEGMENT_DATA,
    SDO_SIZE_INDICATED,
    ClientCommand,
    ServerCommand,
    sdo_expedited_size,
    sdo_initiate,
    sdo_segment,
    sdo_specifier,
)
from hil.canopen.sdo_block import BlockDownload, BlockUpload, Phase, block_size, is_initiate

__all__ = ["ClientCommand", "ServerCommand"]  # re-exported: declared in hil.canopen.protocol

log = logging.getLogger(__name__)

HEADER = struct.Struct("<BHB")  # command byte, index, subindex
SIZE = struct.Struct("<I")
DEFAULT_TIMEOUT = 1.0  # s without a frame before the server aborts a segmented or block transfer
BLOCK_SIZE = 127  # segments per sub-block the server asks for in a block download
_BLOCK_ABORT = sdo_initiate(ClientCommand.ABORT)  # in a download sub-block only this byte is an abort


class Transfer(Enum):
    IDLE = "idle"
    DOWNLOADING = "downloading"
    UPLOADING = "uploading"
    BLOCK_DOWNLOADING = "block downloading"
    BLOCK_UPLOADING = "block uploading"


IDLE = Transfer.IDLE  # compared on every poll: a module global, not an Enum class attribute


class ObjectAccess(Protocol):
    """What the server needs of its node."""

    def sdo_read(self, index: int, subindex: int) -> bytes:
        """The object's bytes; raises SdoAbort."""
        ...

    def sdo_check_write(self, index: int, subindex: int) -> None:
        """Raise SdoAbort when the object cannot be written at all (before any data arrives)."""
        ...

    def sdo_write(self, index: int, subindex: int, data: bytes) -> None:
        """Store ``data``; raises SdoAbort."""
        ...

    def sdo_size(self, index: int, subindex: int) -> int | None:
        """The object's size in bytes, None for variable-length objects."""
        ...


@dataclass
class SdoCounters:
    requests: int = 0
    aborts_sent: int = 0
    aborts_received: int = 0
    malformed: int = 0
    timeouts: int = 0


def abort_frame(index: int, subindex: int, code: int) -> bytes:
    return HEADER.pack(sdo_initiate(ServerCommand.ABORT), index, subindex) + SIZE.pack(code)


class SdoServer:
    """One SDO server channel (the default SDO: 0x600+id requests, 0x580+id responses)."""

    #: the block transfers' classes (a test's broken server replaces one)
    block_download: type[BlockDownload] = BlockDownload
    block_upload: type[BlockUpload] = BlockUpload

    def __init__(self, access: ObjectAccess, timeout: float = DEFAULT_TIMEOUT, blksize: int = BLOCK_SIZE) -> None:
        self.access = access
        self.timeout = timeout
        self.blksize = blksize
        self._outbox: deque[bytes] = deque()  # an upload sub-block's segments not sent yet
        self.counters = SdoCounters()
        self._reset()

    def reset(self) -> None:
        """Drop any open transfer (NMT reset)."""
        self._reset()

    def _reset(self) -> None:
        self.state = Transfer.IDLE
        self._index = 0
        self._subindex = 0
        self._toggle = 0
        self._buffer = bytearray()
        self._expected: int | None = None
        self._deadline = 0.0
        self._block: BlockDownload | BlockUpload | None = None
        self._outbox.clear()

    @property
    def busy(self) -> bool:
        return self.state is not IDLE

    @property
    def deadline(self) -> float | None:
        """When an open transfer times out (or, while a sub-block goes out, its next segment is due), None
        when idle. Idle, :meth:`poll` has nothing to do either (segments wait only in an open block
        upload), so the node calls neither while :attr:`state` is IDLE."""
        return None if self.state is IDLE else self._deadline

    def poll(self, now: float) -> bytes | None:
        """The next segment of an upload sub-block, the abort frame of a transfer that timed out at
        ``now``, else None."""
        if self._outbox:
            frame = self._outbox.popleft()
            if not self._outbox:
                self._deadline = now + self.timeout
            return frame
        if self.state is not IDLE and now >= self._deadline:
            index, subindex = self._index, self._subindex
            self.counters.timeouts += 1
            self._reset()
            return self._abort(index, subindex, AbortCode.TIMEOUT)
        return None

    def handle(self, data: bytes, now: float) -> bytes | None:
        """The response to one request; an abort frame for anything the server refuses."""
        self.counters.requests += 1
        padded = bytes(data[:8]).ljust(8, b"\x00")
        command, index, subindex = HEADER.unpack_from(padded)
        try:
            if len(data) != 8:
                self.counters.malformed += 1
                raise SdoAbort(AbortCode.COMMAND_SPECIFIER, f"SDO request of {len(data)} bytes")
            ccs = sdo_specifier(command)
            if self._block is not None and command != _BLOCK_ABORT and self._in_block(command, ccs):
                index, subindex = self._block.index, self._block.subindex
                return self._block_frame(command, padded, now)
            if ccs == ClientCommand.ABORT:
                self.counters.aborts_received += 1
                self._reset()
                return None
            if ccs == ClientCommand.INITIATE_DOWNLOAD:
                return self._initiate_download(command, index, subindex, padded, now)
            if ccs == ClientCommand.INITIATE_UPLOAD:
                return self._initiate_upload(index, subindex, now)
            if ccs == ClientCommand.DOWNLOAD_SEGMENT:
                index, subindex = self._index, self._subindex
                return self._download_segment(command, padded, now)
            if ccs == ClientCommand.UPLOAD_SEGMENT:
                index, subindex = self._index, self._subindex
                return self._upload_segment(command, now)
            if ccs == ClientCommand.BLOCK_DOWNLOAD and is_initiate(command):
                return self._initiate_block_download(command, index, subindex, padded, now)
            if ccs == ClientCommand.BLOCK_UPLOAD and is_initiate(command):
                return self._initiate_block_upload(command, index, subindex, padded, now)
            if ccs in _BLOCK_SPECIFIERS:
                self.counters.malformed += 1
                raise SdoAbort(AbortCode.COMMAND_SPECIFIER, f"block frame 0x{command:02X} without an initiate")
            self.counters.malformed += 1
            raise SdoAbort(AbortCode.COMMAND_SPECIFIER, f"command specifier {ccs} not supported")
        except SdoAbort as exc:
            log.info("SDO 0x%04X:%02X: %s", index, subindex, exc)
            self._reset()
            return self._abort(index, subindex, exc.code)

    def _abort(self, index: int, subindex: int, code: AbortCode) -> bytes:
        self.counters.aborts_sent += 1
        return abort_frame(index, subindex, code)

    # --- download (client writes) ----------------------------------------------------------------
    def _initiate_download(self, command: int, index: int, subindex: int, data: bytes, now: float) -> bytes:
        self._reset()
        expedited = bool(command & SDO_EXPEDITED)
        size_indicated = bool(command & SDO_SIZE_INDICATED)
        self.access.sdo_check_write(index, subindex)
        if expedited:
            payload = data[4 : 4 + sdo_expedited_size(command)]
            if not size_indicated:
                payload = self._unsized(index, subindex, payload)
            self.access.sdo_write(index, subindex, payload)
        else:
            expected = SIZE.unpack_from(data, 4)[0] if size_indicated else None
            size = self.access.sdo_size(index, subindex)
            if expected is not None and size is not None and expected != size:
                raise SdoAbort(AbortCode.LENGTH_MISMATCH, f"{expected} bytes announced for a {size}-byte object")
            self.state = Transfer.DOWNLOADING
            self._index, self._subindex = index, subindex
            self._expected = expected
            self._deadline = now + self.timeout
        return HEADER.pack(sdo_initiate(ServerCommand.INITIATE_DOWNLOAD), index, subindex) + bytes(4)

    def _unsized(self, index: int, subindex: int, payload: bytes) -> bytes:
        """An expedited download without size: the object's own size decides how many bytes count."""
        try:
            size = len(self.access.sdo_read(index, subindex))
        except SdoAbort:
            return payload
        return payload[:size] if size <= SDO_EXPEDITED_MAX else payload

    def _download_segment(self, command: int, data: bytes, now: float) -> bytes:
        if self.state is not Transfer.DOWNLOADING:
            self.counters.malformed += 1
            raise SdoAbort(AbortCode.COMMAND_SPECIFIER, "download segment without an initiate")
        toggle = (command >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbort(AbortCode.TOGGLE_BIT, "download segment toggle bit")
        unused = (command >> 1) & 0x7
        self._buffer += data[1 : 1 + SDO_SEGMENT_DATA - unused]
        response = bytes([sdo_segment(ServerCommand.DOWNLOAD_SEGMENT, toggle)]) + bytes(SDO_SEGMENT_DATA)
        if command & SDO_LAST_SEGMENT:
            index, subindex, payload, expected = self._index, self._subindex, bytes(self._buffer), self._expected
            self._reset()
            if expected is not None and len(payload) != expected:
                code = AbortCode.LENGTH_TOO_HIGH if len(payload) > expected else AbortCode.LENGTH_TOO_LOW
                raise SdoAbort(code, f"{len(payload)} bytes received, {expected} announced")
            self.access.sdo_write(index, subindex, payload)
            return response
        if len(self._buffer) > 0xFFFF:
            raise SdoAbort(AbortCode.OUT_OF_MEMORY, "segmented download too long")
        self._toggle ^= 1
        self._deadline = now + self.timeout
        return response

    # --- upload (client reads) -------------------------------------------------------------------
    def _initiate_upload(self, index: int, subindex: int, now: float) -> bytes:
        self._reset()
        payload = self.access.sdo_read(index, subindex)
        if len(payload) <= SDO_EXPEDITED_MAX:
            unused = SDO_EXPEDITED_MAX - len(payload)
            command = sdo_initiate(ServerCommand.INITIATE_UPLOAD) | unused << 2 | SDO_EXPEDITED | SDO_SIZE_INDICATED
            return HEADER.pack(command, index, subindex) + payload.ljust(SDO_EXPEDITED_MAX, b"\x00")
        self.state = Transfer.UPLOADING
        self._index, self._subindex = index, subindex
        self._buffer = bytearray(payload)
        self._deadline = now + self.timeout
        command = sdo_initiate(ServerCommand.INITIATE_UPLOAD) | SDO_SIZE_INDICATED
        return HEADER.pack(command, index, subindex) + SIZE.pack(len(payload))

    def _upload_segment(self, command: int, now: float) -> bytes:
        if self.state is not Transfer.UPLOADING:
            self.counters.malformed += 1
            raise SdoAbort(AbortCode.COMMAND_SPECIFIER, "upload segment without an initiate")
        toggle = (command >> 4) & 1
        if toggle != self._toggle:
            raise SdoAbort(AbortCode.TOGGLE_BIT, "upload segment toggle bit")
        chunk = bytes(self._buffer[:SDO_SEGMENT_DATA])
        del self._buffer[:SDO_SEGMENT_DATA]
        last = not self._buffer
        response = bytes([sdo_segment(ServerCommand.UPLOAD_SEGMENT, toggle, SDO_SEGMENT_DATA - len(chunk), last)])
        response += chunk.ljust(SDO_SEGMENT_DATA, b"\x00")
        if last:
            self._reset()
        else:
            self._toggle ^= 1
            self._deadline = now + self.timeout
        return response

    # --- block transfer (hil.canopen.sdo_block) ----------------------------------------------------
    def _initiate_block_download(self, command: int, index: int, subindex: int, data: bytes, now: float) -> bytes:
        self._reset()
        self.access.sdo_check_write(index, subindex)
        expected = SIZE.unpack_from(data, 4)[0] if command & SDO_BLOCK_SIZE else None
        size = self.access.sdo_size(index, subindex)
        if expected is not None and size is not None and expected != size:
            raise SdoAbort(AbortCode.LENGTH_MISMATCH, f"{expected} bytes announced for a {size}-byte object")
        block = self.block_download(index, subindex, bool(command & SDO_BLOCK_CRC), expected, self.blksize)
        self._open_block(block, Transfer.BLOCK_DOWNLOADING, now)
        return block.initiate_answer()

    def _initiate_block_upload(self, command: int, index: int, subindex: int, data: bytes, now: float) -> bytes:
        self._reset()
        blksize = block_size(data[4])
        threshold = data[5]  # pst: at most this many bytes may go as an expedited or segmented upload
        payload = self.access.sdo_read(index, subindex)
        if threshold and len(payload) <= threshold:
            return self._initiate_upload(index, subindex, now)
        block = self.block_upload(index, subindex, payload, bool(command & SDO_BLOCK_CRC), blksize)
        self._open_block(block, Transfer.BLOCK_UPLOADING, now)
        return block.initiate_answer()

    def _open_block(self, block: BlockDownload | BlockUpload, state: Transfer, now: float) -> None:
        self.state = state
        self._block = block
        self._index, self._subindex = block.index, block.subindex
        self._deadline = now + self.timeout

    def _in_block(self, command: int, ccs: int) -> bool:
        """Whether a frame belongs to the open block transfer: every frame of a download sub-block, else
        the block frames but a new initiate (which, as any initiate, ends the open transfer)."""
        if isinstance(self._block, BlockDownload) and self._block.phase is Phase.SUB_BLOCK:
            return True
        return ccs in _BLOCK_SPECIFIERS and not is_initiate(command)

    def _block_frame(self, command: int, data: bytes, now: float) -> bytes | None:
        block = self._block
        self._deadline = now + self.timeout
        if isinstance(block, BlockDownload):
            answer = block.on_frame(command, data, self.access)
            if block.done:
                self._reset()
            return answer
        assert block is not None
        self._outbox.clear()  # an answer while a sub-block goes out: the rest of it is not wanted
        frames = block.on_frame(command, data)
        if not frames:
            self._reset()
            return None
        self._outbox.extend(frames[1:])
        if self._outbox:
            self._deadline = now  # the next segment at once (poll)
        return frames[0]


_BLOCK_SPECIFIERS = (ClientCommand.BLOCK_DOWNLOAD, ClientCommand.BLOCK_UPLOAD)
