"""SDO server (CiA 301 §7.2.4): expedited and segmented upload and download.

:meth:`SdoServer.handle` takes one request (the 8 data bytes of the client's 0x600+id frame) and
returns the 8-byte response, or None when the protocol wants no answer (an abort from the client).
Every refused request is answered with an abort frame and a code from
:class:`~hil.canopen.errors.AbortCode`; nothing a client sends raises out of ``handle``. Object
access goes through the :class:`ObjectAccess` seam (the node checks access rights, limits and its
own rules there). Block transfer is not implemented: its command specifiers are answered with
0x05040001.
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from hil.canopen.errors import AbortCode, SdoAbort
from hil.canopen.protocol import (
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

__all__ = ["ClientCommand", "ServerCommand"]  # re-exported: declared in hil.canopen.protocol

log = logging.getLogger(__name__)

HEADER = struct.Struct("<BHB")  # command byte, index, subindex
SIZE = struct.Struct("<I")
DEFAULT_TIMEOUT = 1.0  # s without a segment before the server aborts a segmented transfer


class Transfer(Enum):
    IDLE = "idle"
    DOWNLOADING = "downloading"
    UPLOADING = "uploading"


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

    def __init__(self, access: ObjectAccess, timeout: float = DEFAULT_TIMEOUT) -> None:
        self.access = access
        self.timeout = timeout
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

    @property
    def busy(self) -> bool:
        return self.state is not IDLE

    @property
    def deadline(self) -> float | None:
        """When an open segmented transfer times out, None when idle."""
        return None if self.state is IDLE else self._deadline

    def poll(self, now: float) -> bytes | None:
        """The abort frame of a segmented transfer that timed out at ``now``, else None."""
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
