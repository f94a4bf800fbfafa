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
from hil.canopen.node import FunctionCode

HEADER = struct.Struct("<BHB")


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
    bus.send(can.Message(arbitration_id=FunctionCode.SDO_RX + node_id, data=request, is_extended_id=False))
    index_sub = request[1:4]
    deadline = tb.now() + timeout
    while (msg := tb.recv_until(deadline)) is not None:
        if msg.arbitration_id != FunctionCode.SDO_TX + node_id or msg.is_extended_id or len(msg.data) != 8:
            continue
        data = bytes(msg.data)
        if data[1:4] != index_sub:
            continue
        if data[0] >> 5 == 4:
            code = struct.unpack_from("<I", data, 4)[0]
            raise SdoClientError(f"node {node_id} aborted: {_abort_text(code)}", code)
        return data
    raise SdoClientError(f"node {node_id} did not answer within {timeout} s")


def sdo_download(
    bus: can.BusABC, node_id: int, index: int, subindex: int, data: bytes, timeout: float = 1.0,
    timebase: Timebase | None = None,
) -> None:
    """Write 1..4 bytes to ``index:subindex`` with an expedited download."""
    if not 1 <= len(data) <= 4:
        raise ValueError("expedited download carries 1..4 bytes")
    command = 0x23 | (4 - len(data)) << 2
    request = HEADER.pack(command, index, subindex) + data.ljust(4, b"\x00")
    response = _exchange(bus, node_id, request, timeout, timebase)
    if response[0] != 0x60:
        raise SdoClientError(f"node {node_id}: unexpected response 0x{response[0]:02X}")


def sdo_upload(
    bus: can.BusABC, node_id: int, index: int, subindex: int, timeout: float = 1.0,
    timebase: Timebase | None = None,
) -> bytes:
    """Read ``index:subindex`` (expedited responses only)."""
    response = _exchange(bus, node_id, HEADER.pack(0x40, index, subindex) + bytes(4), timeout, timebase)
    if response[0] & 0xE3 != 0x43:
        raise SdoClientError(f"node {node_id}: not an expedited upload response (0x{response[0]:02X})")
    return response[4 : 8 - ((response[0] >> 2) & 0x3)]
