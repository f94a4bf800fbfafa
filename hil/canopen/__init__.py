"""A small generic CANopen slave stack (CiA 301): object dictionary as data, SDO, NMT, PDO, EMCY.

The protocol's numbers (COB-IDs, NMT, SDO command specifiers, CiA 402 words) are declared once in
:mod:`hil.canopen.protocol`, for the stack and for every master that talks to it.

The python ``canopen`` library is used as the independent peer in tests, never inside the stack.
"""

from hil.canopen.errors import AbortCode, CanopenError, OdDeclarationError, SdoAbort
from hil.canopen.node import CanopenSlave
from hil.canopen.od import Access, DataType, Entry, ObjectDef, ObjectDictionary, ObjectKind, ObjectStore
from hil.canopen.pdo import Direction, PdoChannel, PdoDefault
from hil.canopen.protocol import EMCY_BASE, EmcyCode, ErrorRegister, FunctionCode, NmtCommand, NmtState

__all__ = [
    "EMCY_BASE",
    "AbortCode",
    "Access",
    "CanopenError",
    "CanopenSlave",
    "DataType",
    "Direction",
    "EmcyCode",
    "Entry",
    "ErrorRegister",
    "FunctionCode",
    "NmtCommand",
    "NmtState",
    "ObjectDef",
    "ObjectDictionary",
    "ObjectKind",
    "ObjectStore",
    "OdDeclarationError",
    "PdoChannel",
    "PdoDefault",
    "SdoAbort",
]
