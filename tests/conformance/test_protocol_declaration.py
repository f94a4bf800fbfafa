"""hil/canopen/protocol.py as byte tables: the numbers every node and master of the suite reads from it."""

from __future__ import annotations

import pytest

from hil.canopen.protocol import (
    EMCY_BASE,
    RPDO_BASES,
    SDO_BLOCK_CRC,
    SDO_BLOCK_SIZE,
    SDO_SCS_BLOCK_DOWNLOAD,
    SDO_SCS_BLOCK_UPLOAD,
    TPDO_BASES,
    BlockCommand,
    ClientCommand,
    FunctionCode,
    ServerCommand,
    State,
    cob_id,
    node_of,
    sdo_block,
    sdo_crc,
    sdo_expedited_size,
    sdo_initiate,
    sdo_segment,
    state_of,
)


def test_cob_ids_of_the_predefined_connection_set() -> None:
    assert [int(f) for f in FunctionCode] == [0x000, 0x080, 0x100, 0x180, 0x200, 0x280, 0x300, 0x380, 0x400, 0x480,
                                              0x500, 0x580, 0x600, 0x700]
    assert "EMCY" not in FunctionCode.__members__  # its own base: an enum member would be an alias of SYNC
    assert cob_id(EMCY_BASE, 5) == 0x085 and cob_id(FunctionCode.HEARTBEAT, 127) == 0x77F
    assert TPDO_BASES == (0x180, 0x280, 0x380, 0x480) and RPDO_BASES == (0x200, 0x300, 0x400, 0x500)
    assert node_of(0x181, FunctionCode.TPDO1) == 1 and node_of(FunctionCode.SYNC, EMCY_BASE) is None
    for bad in (0, 128, -1):
        with pytest.raises(ValueError):
            cob_id(FunctionCode.SDO_RX, bad)


# (command byte, how it is made): CiA 301 §7.2.4.3's initiate and segment frames
SDO_BYTES = [
    (0x40, lambda: sdo_initiate(ClientCommand.INITIATE_UPLOAD)),
    (0x2F, lambda: sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, 1)),
    (0x2B, lambda: sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, 2)),
    (0x23, lambda: sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, 4)),
    (0x4B, lambda: sdo_initiate(ServerCommand.INITIATE_UPLOAD, 2)),
    (0x60, lambda: sdo_initiate(ServerCommand.INITIATE_DOWNLOAD)),
    (0x80, lambda: sdo_initiate(ServerCommand.ABORT)),
    (0x70, lambda: sdo_segment(ClientCommand.UPLOAD_SEGMENT, 1)),
    (0x0B, lambda: sdo_segment(ServerCommand.UPLOAD_SEGMENT, 0, unused=5, last=True)),
    (0x30, lambda: sdo_segment(ServerCommand.DOWNLOAD_SEGMENT, 1)),
    # block transfer (CiA 301 §7.2.4.3.9-§7.2.4.3.16)
    (0xA4, lambda: sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.INITIATE, SDO_BLOCK_CRC)),
    (0xA3, lambda: sdo_block(ClientCommand.BLOCK_UPLOAD, BlockCommand.START)),
    (0xC6, lambda: sdo_block(SDO_SCS_BLOCK_UPLOAD, BlockCommand.INITIATE, SDO_BLOCK_CRC | SDO_BLOCK_SIZE)),
    (0xC6, lambda: sdo_block(ClientCommand.BLOCK_DOWNLOAD, BlockCommand.INITIATE, SDO_BLOCK_CRC | SDO_BLOCK_SIZE)),
    (0xA2, lambda: sdo_block(SDO_SCS_BLOCK_DOWNLOAD, BlockCommand.ACK)),
    (0xD5, lambda: sdo_block(SDO_SCS_BLOCK_UPLOAD, BlockCommand.END, unused=5)),
]


@pytest.mark.parametrize(("byte", "make"), SDO_BYTES, ids=[f"0x{b:02X}" for b, _ in SDO_BYTES])
def test_sdo_command_bytes(byte: int, make: object) -> None:
    assert callable(make) and make() == byte


def test_block_crc_is_crc16_ccitt_from_zero() -> None:
    assert sdo_crc(b"123456789") == 0x31C3  # CRC-16/XMODEM's check value (poly 0x1021, init 0)
    assert sdo_crc(b"") == 0 and sdo_crc(b"6789", sdo_crc(b"12345")) == 0x31C3


def test_expedited_sizes_and_states() -> None:
    assert [sdo_expedited_size(b) for b in (0x4F, 0x4B, 0x47, 0x43, 0x42)] == [1, 2, 3, 4, 4]
    with pytest.raises(ValueError):
        sdo_initiate(ClientCommand.INITIATE_DOWNLOAD, 5)
    assert [state_of(w) for w in (0x0250, 0x0231, 0x0233, 0x0237, 0x0217, 0x021F, 0x0218, 0x0000)] == [
        State.SWITCH_ON_DISABLED, State.READY_TO_SWITCH_ON, State.SWITCHED_ON, State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE, State.FAULT, State.NOT_READY_TO_SWITCH_ON]
