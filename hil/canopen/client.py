"""A minimal expedited SDO client, for command-line tools (``hil drive inject``) on any bus.

Tests use the python ``canopen`` library as the client; this one exists so a CLI command can
write one object through whatever bus it was given (including the emulated bus in lock-step mode,
whose clock the waits use) without setting up a canopen Network.
"""

from __future__ import annotations

import struct

import can

from hil.bus.timebase import Timebase, timebase_for
from hil.canopen.errors import AbortCode, CanopenError
from hil.canopen.protocol import (
    SDO_EXPEDITED,
    SDO_EXPEDITED_MAX,
    SDO_SIZE_INDICATED,
    ClientCommand,
    FunctionCode,
    ServerCommand,
    cob_id,
    sdo_expedited_size,
    sdo_initiate,
    sdo_specifier,
)
from hil.canopen.sdo import HEADER  # command byte, index, subindex: the server's layout


class SdoClientError(CanopenError):
    """The server aborted, or did not answer in time."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.code = code


def _abort_text(code: int) -> str:
    try:
        return f"0x{code:08X} ({AbortCode(code).name})"
    except ValueError:
        return f"0x{code:08X}"


def _exchange(bus: can.BusABC, node_id: int, request: bytes, timeout: float, timebase: Timebase | None) -> bytes:
    tb = timebase if timebase is not None else timebase_for(bus)
    bus.send(can.Message(arbitration_id=cob_id(FunctionCode.SDO_RX, node_id), data=request, is_extended_id=False))
    index_sub = request[1:4]
    deadline = tb.now() + timeout
    while (msg := tb.recv_until(deadline)) is not None:
        if msg.arbitration_id != cob_id(FunctionCode.SDO_TX, node_id) or msg.is_extended_id or len(msg.data) != 8:
            continue
        data = bytes(msg.data)
        if data[1:4] != index_sub:
            continue
        if sdo_specifier(data[0]) == ServerCommand.ABORT:
            code = struct.unpack_from("<I", data, 4)[0]
            raise SdoClientError(f"node {node_id} aborted: {_abort_text(code)}", code)
        return data
    raise SdoClientError(f"node {node_id} did not answer within {timeout} s")


def sdo_download(
    bus: can.BusABC, node_id: int, index: int, subindex: int, data: bytes, timeout: float = 1.0,
    timebase: Timebase | None = None,
) -> None:
    """Write 1..4 bytes to ``index:subindex`` with an expedited download."""
    command = sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, len(data))  # ValueError outside 1..4 bytes
    request = HEADER.pack(command, index, subindex) + data.ljust(SDO_EXPEDITED_MAX, b"\x00")
    response = _exchange(bus, node_id, request, timeout, timebase)
    if response[0] != sdo_initiate(ServerCommand.INITIATE_DOWNLOAD):
        raise SdoClientError(f"node {node_id}: unexpected response 0x{response[0]:02X}")


def sdo_upload(
    bus: can.BusABC, node_id: int, index: int, subindex: int, timeout: float = 1.0,
    timebase: Timebase | None = None,
) -> bytes:
    """Read ``index:subindex`` (expedited responses only)."""
    request = HEADER.pack(sdo_initiate(ClientCommand.INITIATE_UPLOAD), index, subindex) + bytes(SDO_EXPEDITED_MAX)
    response = _exchange(bus, node_id, request, timeout, timebase)
    expedited = SDO_EXPEDITED | SDO_SIZE_INDICATED
    if sdo_specifier(response[0]) != ServerCommand.INITIATE_UPLOAD or response[0] & expedited != expedited:
        raise SdoClientError(f"node {node_id}: not an expedited upload response (0x{response[0]:02X})")
    return response[4 : 4 + sdo_expedited_size(response[0])]
