"""Errors and protocol codes of the CANopen slave stack (CiA 301), codes as IntEnums.

    HilError
     +-- CanopenError          base of this package's errors
          +-- OdDeclarationError  an object dictionary declaration is inconsistent (raised at import)
          +-- SdoAbort            an access the SDO server answers with an abort code (never escapes
                                  the node: the server turns it into the abort frame)
"""

from __future__ import annotations

from enum import IntEnum

from hil.errors import HilError


class AbortCode(IntEnum):
    """SDO abort codes (CiA 301 Table 22) that this stack sends."""

    TOGGLE_BIT = 0x05030000
    TIMEOUT = 0x05040000
    COMMAND_SPECIFIER = 0x05040001
    BLOCK_SIZE = 0x05040002  # block transfer: blksize 0 or above 127
    SEQUENCE_NUMBER = 0x05040003  # block transfer: seqno 0 or above blksize
    CRC = 0x05040004  # block download: the client's CRC is not that of the data
    OUT_OF_MEMORY = 0x05040005
    UNSUPPORTED_ACCESS = 0x06010000
    WRITE_ONLY = 0x06010001
    READ_ONLY = 0x06010002
    NO_OBJECT = 0x06020000
    NOT_MAPPABLE = 0x06040041
    PDO_LENGTH = 0x06040042
    GENERAL_INCOMPATIBILITY = 0x06040043
    LENGTH_MISMATCH = 0x06070010
    LENGTH_TOO_HIGH = 0x06070012
    LENGTH_TOO_LOW = 0x06070013
    NO_SUBINDEX = 0x06090011
    VALUE_RANGE = 0x06090030
    GENERAL = 0x08000000
    DEVICE_STATE = 0x08000022


class CanopenError(HilError):
    """Base of the CANopen stack's errors."""


class OdDeclarationError(CanopenError, ValueError):
    """An object dictionary declaration is inconsistent (duplicate index, bad default, ...)."""


class SdoAbort(CanopenError):
    """An object access refused with a CiA 301 abort code."""

    def __init__(self, code: AbortCode, detail: str = "") -> None:
        self.code = code
        super().__init__(f"SDO abort 0x{int(code):08X} ({code.name}){': ' + detail if detail else ''}")
